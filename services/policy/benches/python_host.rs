//! The Python policy host's overhead per cycle beside the Rust service's, in the same run: a
//! KeypointFrame is published (stamped `t_tracked_ns`) to `pp-policy`, which answers with its
//! ActionFrame (stamped `t_action_ns` when written); the difference is the service's receive
//! to publish time, wake-up included. Both peers run the same scripted circle (Rust's
//! `scripted` backend, python/examples/circle_policy.py), a few microseconds of arithmetic, so
//! the difference is the host, not a model. The peers alternate, round by round, so that the
//! machine's noise falls on both.
//!
//!   source scripts/env.sh
//!   cargo bench -p pp_policy --bench python_host [-- --cycles 300 --rounds 3 --hz 20]

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pp_runtime::ipc::Ipc;
use pp_runtime::monotonic_ns;
use pp_runtime::testing::TestDeployment;
use shared_types::{ActionFrame, KeypointFrame, TrackingStatus};

fn arg(args: &[String], name: &str, default: f64) -> f64 {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse().expect("a number"))
        .unwrap_or(default)
}

fn quantiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99), v[v.len() - 1])
}

fn frame(cycle: u64) -> KeypointFrame {
    // SAFETY: KeypointFrame is plain old data; all zeros is a valid value.
    let mut f: KeypointFrame = unsafe { core::mem::zeroed() };
    f.cycle_id = cycle;
    f.epoch = 1;
    f.frame_seq = cycle;
    f.stamps.cycle_epoch = 1;
    f.object_count = 6;
    f.object_visible_mask = 0b11_1111;
    f.tracking = TrackingStatus::Ok as u32;
    for (i, p) in f.robot_points_m.iter_mut().enumerate() {
        *p = [0.45 + 0.01 * i as f64, 0.0, 0.30];
    }
    f
}

fn start(t: &TestDeployment, python: Option<&Path>) -> Child {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let policy = match python {
        None => "[policy]\nbackend = \"scripted\"\n".to_owned(),
        Some(py) => format!(
            "[policy]\nbackend = \"python\"\n[policy.python]\ninterpreter = \"{}\"\npolicy = \"{}:CirclePolicy\"\n",
            py.display(),
            repo.join("python/examples/circle_policy.py").display()
        ),
    };
    let config = t.write_config(&policy);
    Command::new(env!("CARGO_BIN_EXE_pp-policy"))
        .arg("--config")
        .arg(config)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start pp-policy")
}

/// One peer's run: `cycles` frames at `hz`; the receive-to-publish time of each answered one.
fn measure(python: Option<&Path>, cycles: u64, hz: f64) -> Vec<f64> {
    let t = TestDeployment::new("pyhost");
    let mut child = start(&t, python);
    let ipc = Ipc::open(&t.deployment(), "bench").expect("node");
    let out = ipc
        .publisher::<KeypointFrame>()
        .expect("keypoints publisher");
    let actions = ipc.subscriber::<ActionFrame>().expect("action subscriber");
    // Until the service answers (the Python host takes a second or two to start).
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut cycle = 0;
    let mut answered = false;
    while !answered {
        assert!(Instant::now() < deadline, "pp-policy never answered");
        cycle += 1;
        out.publish(&frame(cycle)).expect("publish");
        std::thread::sleep(Duration::from_millis(50));
        actions.drain(|_| answered = true).expect("drain");
    }
    let period = Duration::from_secs_f64(1.0 / hz);
    let mut samples = Vec::with_capacity(cycles as usize);
    for _ in 0..cycles {
        cycle += 1;
        out.publish_in_place(|f| {
            *f = frame(cycle);
            f.stamps.t_tracked_ns = monotonic_ns();
            true
        })
        .expect("publish");
        std::thread::sleep(period);
        actions
            .drain(|a| {
                if a.stamps.t_tracked_ns != 0 {
                    samples.push((a.stamps.t_action_ns - a.stamps.t_tracked_ns) as f64 / 1e3);
                }
            })
            .expect("drain");
    }
    // SAFETY: kill with a valid pid and signal.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    samples
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cycles = arg(&args, "--cycles", 300.0) as u64;
    let rounds = arg(&args, "--rounds", 3.0) as usize;
    let hz = arg(&args, "--hz", 20.0);
    let python = std::env::var_os("POINTPOLICY_PYTHON")
        .map(std::path::PathBuf::from)
        .expect("POINTPOLICY_PYTHON: source scripts/env.sh");
    let (mut rust, mut py) = (Vec::new(), Vec::new());
    for round in 0..rounds {
        rust.extend(measure(None, cycles, hz));
        py.extend(measure(Some(&python), cycles, hz));
        eprintln!("round {} of {rounds} done", round + 1);
    }
    let (n_rust, n_py) = (rust.len(), py.len());
    let (r50, r99, rmax) = quantiles(rust);
    let (p50, p99, pmax) = quantiles(py);
    println!(
        "policy service, receive to publish (t_action - t_tracked), {cycles} cycles x {rounds} rounds at {hz} Hz"
    );
    println!("| peer | cycles | p50 µs | p99 µs | max µs |");
    println!("|---|---|---|---|---|");
    println!("| Rust (`scripted`) | {n_rust} | {r50:.0} | {r99:.0} | {rmax:.0} |");
    println!(
        "| Python host (`python`, circle_policy.py) | {n_py} | {p50:.0} | {p99:.0} | {pmax:.0} |"
    );
    println!(
        "Python / Rust: p50 {:.1}x, p99 {:.1}x",
        p50 / r50,
        p99 / r99
    );
}
