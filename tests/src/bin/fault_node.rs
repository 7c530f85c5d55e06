//! `pp-fault-node MODE [ARGS]`: a child process that misbehaves on purpose, for the launcher's
//! fault tests (the dora-rs way: faulty nodes live beside the tests that use them).
//!
//! - `crash MS CODE`: run MS milliseconds, then exit with CODE.
//! - `steady`: run until SIGTERM, then exit 0.
//! - `ignore-sigterm`: ignore SIGTERM; only SIGKILL ends it.
//! - `hang`: never read input, never exit by itself (SIGTERM still ends it).

use std::time::Duration;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map(String::as_str).unwrap_or("");
    println!("fault node {mode} pid {}", std::process::id());
    match mode {
        "crash" => {
            let ms: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(100);
            let code: i32 = args.get(3).and_then(|a| a.parse().ok()).unwrap_or(1);
            std::thread::sleep(Duration::from_millis(ms));
            eprintln!("crashing with exit {code}");
            std::process::exit(code);
        }
        "steady" => wait_for_sigterm(),
        "ignore-sigterm" => {
            // SAFETY: setting a signal disposition in a single-threaded process.
            unsafe { libc::signal(libc::SIGTERM, libc::SIG_IGN) };
            loop {
                std::thread::sleep(Duration::from_secs(60));
            }
        }
        "hang" => loop {
            std::thread::sleep(Duration::from_secs(60));
        },
        other => {
            eprintln!(
                "usage: pp-fault-node crash MS CODE | steady | ignore-sigterm | hang (got {other:?})"
            );
            std::process::exit(2);
        }
    }
}

fn wait_for_sigterm() {
    // SAFETY: blocks SIGTERM then waits for it synchronously; no handler runs.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
        let mut sig = 0;
        libc::sigwait(&set, &mut sig);
    }
    println!("steady node got SIGTERM, exiting 0");
    std::process::exit(0);
}
