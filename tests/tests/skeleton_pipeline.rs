//! The skeleton deployment (every service, test-pattern camera, scripted policy, loopback arm)
//! passes frames end to end: commands flow every cycle, the watchdog runs, nothing restarts,
//! and the deployment leaves no iceoryx2 resource behind.

mod common;

use std::process::{Command, Stdio};

use common::{bin, skeleton_config};
use pp_runtime::testing::TestDeployment;

#[test]
fn skeleton_pipeline_runs_end_to_end() {
    let t = TestDeployment::new("skeleton");
    let config = skeleton_config(&t, "");
    let report = t.dir.join("report.json");
    let out = Command::new(bin("pointpolicy"))
        .args(["run", "--duration", "6", "--config"])
        .arg(&config)
        .arg("--report-json")
        .arg(&report)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("== pointpolicy report"), "{stdout}");

    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for s in r["services"].as_array().unwrap() {
        assert_eq!(s["restarts"], 0, "{s}");
        assert_eq!(s["heartbeat_seen"], true, "{s}");
        assert_eq!(
            s["exit"], "exit 0",
            "every service stops cleanly on SIGTERM: {s}"
        );
    }
    // 6 s at 6 Hz is 36 cycles; start-up takes some of them.
    let commands = r["commands"]["total"].as_u64().unwrap();
    assert!(commands >= 24, "only {commands} commands\n{stdout}");
    let run_s = r["verdict_time_s"]["run"].as_f64().unwrap();
    assert!(
        run_s > 3.0,
        "the watchdog let the pipeline run only {run_s} s\n{stdout}"
    );
    assert_eq!(r["stops"], 0);
    let e2e = &r["latency"]["capture->command"];
    assert!(e2e["samples"].as_u64().unwrap() >= 20, "{e2e}");
    // The whole cycle must fit its 166.7 ms deadline by far on any machine.
    assert!(e2e["p99_ms"].as_f64().unwrap() < 100.0, "{e2e}");
    assert!(r["latency"]["bridge"]["samples"].as_u64().unwrap() >= 20);
    // The histogram behind the figures, for pooling runs: every cycle in it, the largest last.
    let histogram = e2e["histogram_us"].as_array().unwrap();
    let counted: u64 = histogram.iter().map(|b| b[1].as_u64().unwrap()).sum();
    assert_eq!(counted, e2e["samples"].as_u64().unwrap(), "{e2e}");
    let largest_ms = histogram.last().unwrap()[0].as_f64().unwrap() / 1e3;
    let max_ms = e2e["max_ms"].as_f64().unwrap();
    assert!(
        (largest_ms - max_ms).abs() <= max_ms * 0.002,
        "{largest_ms} vs {max_ms}"
    );
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}
