//! The launcher restarts a crashing child with back-off, reaps every child, escalates to
//! SIGKILL for one that ignores SIGTERM, and leaves no process behind on Ctrl-C (SIGINT).

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Lines, bin, proc_state, signal, wait_with_deadline};
use pp_runtime::testing::TestDeployment;

fn restart_delay_ms(line: &str) -> Option<u64> {
    let rest = line.split("restarting in ").nth(1)?;
    rest.split(" ms").next()?.parse().ok()
}

fn pid_of(line: &str) -> Option<u32> {
    line.split("(pid ").nth(1)?.split(')').next()?.parse().ok()
}

#[test]
fn crashing_child_is_restarted_with_back_off_and_sigint_leaves_no_process() {
    let t = TestDeployment::new("launcher");
    let fault = bin("pp-fault-node").display().to_string();
    let config = t.write_config(&format!(
        r#"
[launcher]
services = []
restart = "on-failure"
restart_delay_ms = 100
restart_delay_max_ms = 400
stop_timeout_ms = 500

[[launcher.extra]]
name = "crasher"
command = ["{fault}", "crash", "100", "3"]

[[launcher.extra]]
name = "stubborn"
command = ["{fault}", "ignore-sigterm"]

[[launcher.extra]]
name = "steady"
command = ["{fault}", "steady"]
"#
    ));
    let mut launcher = Command::new(bin("pointpolicy"))
        .args(["run", "--config"])
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut out = Lines::of(&mut launcher);

    // Four crashes: delays 100, 200, 400, 400 ms (doubling, capped).
    let mut delays = Vec::new();
    for _ in 0..4 {
        let l = out
            .wait_for(Duration::from_secs(10), |l| {
                l.contains("crasher exited (exit 3)")
            })
            .unwrap_or_else(|| panic!("no restart line; output so far:\n{}", out.seen.join("\n")));
        delays.push(restart_delay_ms(&l).expect("delay in the line"));
    }
    assert_eq!(delays, [100, 200, 400, 400]);

    // Every crashed instance was reaped: no zombie among the earlier crasher pids.
    let crasher_pids: Vec<u32> = out
        .seen
        .iter()
        .filter(|l| l.contains("started crasher"))
        .filter_map(|l| pid_of(l))
        .collect();
    assert!(crasher_pids.len() >= 4, "{crasher_pids:?}");
    for pid in &crasher_pids[..crasher_pids.len() - 1] {
        assert_ne!(
            proc_state(*pid),
            Some('Z'),
            "crasher {pid} left as a zombie"
        );
    }
    let all_pids: Vec<u32> = out
        .seen
        .iter()
        .filter(|l| l.contains(" (pid "))
        .filter_map(|l| pid_of(l))
        .collect();

    signal(&launcher, libc::SIGINT);
    let status = wait_with_deadline(&mut launcher, Duration::from_secs(10));
    out.drain(Duration::from_secs(2));
    assert_eq!(
        status.code(),
        Some(0),
        "launcher exit; output:\n{}",
        out.seen.join("\n")
    );
    assert!(
        out.seen
            .iter()
            .any(|l| l.contains("needed SIGKILL at shutdown: stubborn")),
        "the SIGTERM-ignoring child must be killed and named:\n{}",
        out.seen.join("\n")
    );
    for pid in all_pids {
        assert_eq!(
            proc_state(pid),
            None,
            "child {pid} still exists after the launcher stopped"
        );
    }
}
