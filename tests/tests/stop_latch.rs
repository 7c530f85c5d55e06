//! A Stop outlives the processes (issue: safety that survives faults). Before, a Stop lived in
//! the watchdog's memory: a restarted watchdog came back in Run after a few good cycles, a
//! crashed and restarted bridge reconnected and ran again, and a lost bridge was only a Hold.
//! Here, on the real watchdog and bridge (loopback arm): a bridge killed mid-run is a Stop,
//! latched on disk; a restarted bridge and a restarted watchdog start in Stop; only
//! `pointpolicy reset` ends it, saying what latched it.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{Service, bin, wait_for_newest as wait_for};
use pp_runtime::ipc::Ipc;
use pp_runtime::latch::StopLatch;
use pp_runtime::testing::TestDeployment;
use shared_types::{RobotMode, RobotState, SafetyState, SafetyVerdict, VerdictReason};

fn state(v: &SafetyVerdict) -> SafetyState {
    SafetyState::try_from(v.state).expect("a verdict state")
}

#[test]
fn a_stop_survives_restarts_of_the_bridge_and_the_watchdog_until_the_operator_resets_it() {
    let t = TestDeployment::new("latch");
    let config = t.write_config(
        "[franka-bridge]\nbackend = \"loopback\"\n[watchdog]\nservices = [\"franka-bridge\"]\n",
    );
    let latch = StopLatch::in_dir(&t.state_dir());
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let verdicts = ipc.subscriber::<SafetyVerdict>().unwrap();
        let states = ipc.subscriber::<RobotState>().unwrap();
        let mut watchdog = Service::start("watchdog", &config);
        let mut bridge = Service::start("franka-bridge", &config);
        // No camera: Hold (stale camera), never Stop.
        let held = wait_for(&verdicts, Duration::from_secs(10), |v| {
            v.reason == VerdictReason::StaleCamera as u32
        });
        assert!(
            held.is_some(),
            "the watchdog never judged the bridge healthy"
        );
        assert_eq!(state(&held.unwrap()), SafetyState::Hold);
        assert!(!latch.is_latched());

        // The bridge dies without a word: Stop within the heartbeat timeout, latched on disk.
        let killed_at = Instant::now();
        bridge.kill();
        let stopped = wait_for(&verdicts, Duration::from_secs(2), |v| {
            state(v) == SafetyState::Stop
        })
        .expect("no Stop after the bridge was killed");
        assert_eq!(stopped.reason, VerdictReason::StaleHeartbeat as u32);
        assert!(
            killed_at.elapsed() < Duration::from_millis(1000),
            "Stop {:?} after the kill",
            killed_at.elapsed()
        );
        let end = Instant::now() + Duration::from_secs(2);
        while !latch.is_latched() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(10));
        }
        let record = latch.latched().expect("the Stop is latched on disk");
        assert_eq!(
            (record.reason.as_str(), record.source.as_deref()),
            ("StaleHeartbeat", Some("franka-bridge"))
        );

        // The bridge comes back: it starts stopped, and the verdict stays Stop.
        let _ = wait_for(&states, Duration::from_millis(50), |_| false); // the dead one's
        let mut bridge = Service::start("franka-bridge", &config);
        let s = wait_for(&states, Duration::from_secs(10), |_| true)
            .expect("no robot state from the restarted bridge");
        assert_eq!(
            s.mode,
            RobotMode::Stopped as u32,
            "the restarted bridge runs again"
        );
        std::thread::sleep(Duration::from_millis(700));
        let v = wait_for(&verdicts, Duration::from_secs(1), |_| true).expect("verdicts");
        assert_eq!(
            state(&v),
            SafetyState::Stop,
            "the verdict left Stop by itself"
        );

        // The watchdog comes back: in Stop from its first verdict.
        watchdog.kill();
        std::thread::sleep(Duration::from_millis(100));
        let _ = wait_for(&verdicts, Duration::from_millis(50), |_| false);
        let mut watchdog = Service::start("watchdog", &config);
        let first = wait_for(&verdicts, Duration::from_secs(10), |_| true)
            .expect("no verdict from the restarted watchdog");
        assert_eq!(
            state(&first),
            SafetyState::Stop,
            "the restarted watchdog forgot the Stop"
        );
        std::thread::sleep(Duration::from_millis(700));
        let v = wait_for(&verdicts, Duration::from_secs(1), |_| true).expect("verdicts");
        assert_eq!(state(&v), SafetyState::Stop);

        // The operator resets it: the command says what latched it; Hold, not Stop, after.
        // Who it was comes from the kernel, not from the environment.
        let out = Command::new(bin("pointpolicy"))
            .args(["reset", "--config"])
            .arg(&config)
            .env("SUDO_USER", "mallory")
            .env("USER", "mallory")
            .output()
            .expect("run pointpolicy reset");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "reset failed: {text} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            text.contains("latched Stop: StaleHeartbeat (source franka-bridge"),
            "{text}"
        );
        // SAFETY: getuid has no preconditions.
        let uid = unsafe { libc::getuid() };
        assert!(text.contains(&format!("(uid {uid}, login uid")), "{text}");
        assert!(!text.contains("mallory"), "{text}");
        assert!(!latch.is_latched());
        let v = wait_for(&verdicts, Duration::from_secs(2), |v| {
            state(v) != SafetyState::Stop
        })
        .expect("still Stop after the reset");
        assert_eq!(state(&v), SafetyState::Hold);
        let s = wait_for(&states, Duration::from_secs(2), |s| {
            s.mode != RobotMode::Stopped as u32
        })
        .expect("the bridge stayed stopped after the reset");
        assert_eq!(s.mode, RobotMode::Holding as u32);
        let history = std::fs::read_to_string(t.state_dir().join("stop-history.log")).unwrap();
        assert!(
            history.contains(&format!("(uid {uid}, login uid")),
            "{history}"
        );

        // Nothing latched: a second reset says so and succeeds.
        let out = Command::new(bin("pointpolicy"))
            .args(["reset", "--config"])
            .arg(&config)
            .output()
            .unwrap();
        assert!(out.status.success());
        assert!(String::from_utf8_lossy(&out.stdout).contains("no Stop is latched"));

        // A bridge shut down on purpose (SIGTERM) is a Hold, not a Stop.
        bridge.stop();
        std::thread::sleep(Duration::from_millis(500));
        let v = wait_for(&verdicts, Duration::from_secs(1), |_| true).expect("verdicts");
        assert_eq!(
            state(&v),
            SafetyState::Hold,
            "a clean bridge shutdown latched a Stop"
        );
        assert!(!latch.is_latched());
        watchdog.stop();
    }
    assert_eq!(
        t.leftovers(),
        Vec::<std::path::PathBuf>::new(),
        "iceoryx2 files left"
    );
}

/// Runs `pointpolicy reset` on `config`: whether it succeeded, and what it said (both streams).
fn reset(config: &Path) -> (bool, String) {
    let out = Command::new(bin("pointpolicy"))
        .args(["reset", "--config"])
        .arg(config)
        .output()
        .expect("run pointpolicy reset");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn a_deleted_or_corrupt_latch_is_a_stop_and_a_reset_needs_a_cell_that_can_resume() {
    let t = TestDeployment::new("latchgone");
    let config = t.write_config(
        "[franka-bridge]\nbackend = \"loopback\"\n[watchdog]\nservices = [\"franka-bridge\"]\n",
    );
    let latch = StopLatch::in_dir(&t.state_dir());
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let verdicts = ipc.subscriber::<SafetyVerdict>().unwrap();
        let states = ipc.subscriber::<RobotState>().unwrap();
        let mut watchdog = Service::start("watchdog", &config);
        let mut bridge = Service::start("franka-bridge", &config);
        wait_for(&verdicts, Duration::from_secs(10), |v| {
            v.reason == VerdictReason::StaleCamera as u32
        })
        .expect("the watchdog never judged the bridge healthy");

        // The record deleted while everything runs: a Stop, not a reset (before, the running
        // watchdog read a missing file as the operator's reset).
        std::fs::remove_file(latch.path()).unwrap();
        wait_for(&verdicts, Duration::from_secs(2), |v| {
            state(v) == SafetyState::Stop
        })
        .expect("a deleted latch did not stop the watchdog");
        wait_for(&states, Duration::from_secs(2), |s| {
            s.mode == RobotMode::Stopped as u32
        })
        .expect("a deleted latch did not stop the bridge");

        // No reset without a watchdog to judge the cell afterwards.
        watchdog.stop();
        let (ok, said) = reset(&config);
        assert!(!ok, "reset with no watchdog: {said}");
        assert!(said.contains("watchdog"), "{said}");
        assert!(latch.is_latched());

        // The watchdog back: it starts in Stop (no record), and the reset now goes through.
        let mut watchdog = Service::start("watchdog", &config);
        let first = wait_for(&verdicts, Duration::from_secs(10), |_| true).expect("verdicts");
        assert_eq!(state(&first), SafetyState::Stop);
        std::thread::sleep(Duration::from_millis(200));
        let (ok, said) = reset(&config);
        assert!(ok, "{said}");
        // The cause: the missing record, or the Stop a service wrote over it meanwhile.
        assert!(said.contains("latched Stop: "), "{said}");
        wait_for(&verdicts, Duration::from_secs(2), |v| {
            state(v) == SafetyState::Hold
        })
        .expect("still Stop after the reset");

        // A corrupt record (a torn write, a full disk): a Stop again.
        std::fs::write(latch.path(), b"{\"state\": \"res").unwrap();
        wait_for(&verdicts, Duration::from_secs(2), |v| {
            state(v) == SafetyState::Stop
        })
        .expect("a corrupt latch did not stop the watchdog");
        let (ok, said) = reset(&config);
        assert!(ok, "{said}");
        assert!(said.contains("latched Stop: "), "{said}");

        // No reset without a bridge: nobody could say the arm is at rest and held.
        std::fs::remove_file(latch.path()).unwrap();
        wait_for(&verdicts, Duration::from_secs(2), |v| {
            state(v) == SafetyState::Stop
        })
        .expect("Stop");
        bridge.kill();
        std::thread::sleep(Duration::from_millis(300));
        let (ok, said) = reset(&config);
        assert!(!ok, "reset with no bridge: {said}");
        assert!(said.contains("not running"), "{said}");
        assert!(latch.is_latched());
        watchdog.stop();
    }
    assert_eq!(
        t.leftovers(),
        Vec::<std::path::PathBuf>::new(),
        "iceoryx2 files left"
    );
}
