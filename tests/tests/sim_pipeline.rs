//! Every service on the simulator (deploy/config/sim.toml): the sim service renders and
//! simulates, the camera and the bridge use their `sim` backends, commands reach the simulated
//! hand in lockstep, and everything stops cleanly with its report.

mod common;

use std::process::{Command, Stdio};

use common::{bin, write_sim_reference};
use pp_geometry::calibration::Calibration;
use pp_runtime::testing::TestDeployment;

#[test]
fn the_pipeline_runs_on_the_simulator_in_lockstep() {
    let t = TestDeployment::new("simpipe");
    let mut table: toml::Table = include_str!("../../deploy/config/sim.toml")
        .parse()
        .unwrap();
    // The test deployment's name and folders; the file's timing (its cycle deadline) stays.
    let mut deployment = table.remove("deployment").unwrap();
    let deployment = deployment.as_table_mut().unwrap();
    deployment.remove("name");
    deployment.remove("state_dir");
    // The deployment's paths are the repository's: the trained policy's model.
    let onnx = table["policy"]["onnx"].as_table_mut().unwrap();
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(onnx["model"].as_str().unwrap());
    onnx.insert("model".into(), model.to_string_lossy().into_owned().into());
    let summary = t.dir.join("sim.json");
    let calibration = t.dir.join("calibration.json");
    let sim = table["sim"].as_table_mut().unwrap();
    sim.insert(
        "summary_path".into(),
        summary.to_string_lossy().into_owned().into(),
    );
    sim.insert(
        "calibration_path".into(),
        calibration.to_string_lossy().into_owned().into(),
    );
    // The annotated reference the main job makes before it runs (scripts/run.sh).
    let reference = t.dir.join("reference");
    let seed = table["sim"]["seed"].as_integer().unwrap() as u64;
    write_sim_reference("bread-on-plate", seed, &reference);
    let tracker = table["tracker"].as_table_mut().unwrap();
    for (key, file) in [
        ("calibration", "calibration.json"),
        ("annotation", "bread_on_plate/reference/annotation.json"),
    ] {
        let path = reference.join(file).to_string_lossy().into_owned();
        tracker.insert(key.into(), path.into());
    }
    let config = t.write_config_with(
        &toml::to_string(&deployment).unwrap(),
        &toml::to_string(&table).unwrap(),
    );
    let report = t.dir.join("report.json");
    let out = Command::new(bin("pointpolicy"))
        .args(["run", "--duration", "14", "--config"])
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

    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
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
