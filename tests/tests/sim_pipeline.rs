//! Every service on the simulator (deploy/config/sim.toml): the sim service renders and
//! simulates, the camera and the bridge use their `sim` backends, commands reach the simulated
//! hand in lockstep, and everything stops cleanly with its report.

mod common;

use common::{run_deployment, sim_deployment};
use pp_geometry::calibration::Calibration;
use pp_runtime::testing::TestDeployment;

#[test]
fn the_pipeline_runs_on_the_simulator_in_lockstep() {
    let t = TestDeployment::new("simpipe");
    let config = sim_deployment(&t, |_| {});
    let summary = t.dir.join("sim.json");
    let calibration = t.dir.join("calibration.json");
    let (stdout, r) = run_deployment(&t, &config, 14);
    for s in r["services"].as_array().unwrap() {
        assert_eq!(s["restarts"], 0, "{s}\n{stdout}");
        assert_eq!(s["exit"], "exit 0", "{s}");
    }
    let run_s = r["verdict_time_s"]["run"].as_f64().unwrap();
    assert!(
        run_s > 5.0,
        "the watchdog let the pipeline run only {run_s} s\n{stdout}"
    );

    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let cycles = s["cycles"].as_u64().unwrap();
    let stalled = s["stalled_cycles"].as_u64().unwrap();
    assert!(cycles >= 30, "{s}");
    assert!(
        stalled * 3 < cycles,
        "most cycles advance on a command, not on the timeout: {s}\n{stdout}"
    );
    assert!(
        s["hand_travel_m"].as_f64().unwrap() > 0.1,
        "the trained policy moves the simulated hand: {s}"
    );
    assert!(s["episodes"][0]["task"] == "bread_on_plate", "{s}");
    let cal =
        Calibration::load(&calibration).expect("the simulator writes its cameras' calibration");
    assert_eq!(cal.cameras.len(), 2);
    assert!(
        r["latency"]["capture->command"]["samples"]
            .as_u64()
            .unwrap()
            >= 20
    );
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}
