//! Object points through the tracker service on the simulator: `pp-sim demos --count 0` writes
//! the calibration and the annotated reference of the episode's start; the pipeline runs with
//! `object_points = 10`; the KeypointFrames carry the triangulated object points, which at the
//! start (objects at rest) lie within 1 cm of the reference's ground truth.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{bin, wait_with_deadline, write_sim_reference};
use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use shared_types::{KeypointFrame, TrackingStatus};

#[test]
fn the_tracker_service_triangulates_the_annotated_object_points() {
    let t = TestDeployment::new("simobj");
    let demos = t.dir.join("demos");
    write_sim_reference("bread-on-plate", 3, &demos);
    let annotation = demos.join("bread_on_plate/reference/annotation.json");
    let ann: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&annotation).unwrap()).unwrap();
    let truth: Vec<[f64; 3]> = serde_json::from_value(ann["ground_truth_3d"].clone()).unwrap();

    let mut table: toml::Table = include_str!("../../deploy/config/sim.toml")
        .parse()
        .unwrap();
    table.remove("deployment");
    // The deployment's paths are the repository's: the trained policy's model.
    let onnx = table["policy"]["onnx"].as_table_mut().unwrap();
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(onnx["model"].as_str().unwrap());
    onnx.insert("model".into(), model.to_string_lossy().into_owned().into());
    table["sim"]
        .as_table_mut()
        .unwrap()
        .insert("seed".into(), 3.into());
    table["sim"].as_table_mut().unwrap().insert(
        "summary_path".into(),
        t.dir.join("sim.json").to_string_lossy().into_owned().into(),
    );
    table["sim"].as_table_mut().unwrap().insert(
        "calibration_path".into(),
        t.dir.join("cal.json").to_string_lossy().into_owned().into(),
    );
    // The recorder's files in the test's folder, not the repository's.
    table["recorder"].as_table_mut().unwrap().insert(
        "folder".into(),
        t.dir
            .join("recordings")
            .to_string_lossy()
            .into_owned()
            .into(),
    );
    let tracker = table["tracker"].as_table_mut().unwrap();
    tracker.insert("object_points".into(), 10.into());
    tracker.insert(
        "calibration".into(),
        demos
            .join("calibration.json")
            .to_string_lossy()
            .into_owned()
            .into(),
    );
    tracker.insert(
        "annotation".into(),
        annotation.to_string_lossy().into_owned().into(),
    );
    let config = t.write_config(&toml::to_string(&table).unwrap());
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let keypoints = ipc.subscriber::<KeypointFrame>().unwrap();
        let mut launcher = Command::new(bin("pointpolicy"))
            .args(["run", "--duration", "10", "--config"])
            .arg(&config)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let (mut frames, mut tracked, mut worst) = (0usize, 0usize, 0.0f64);
        let end = Instant::now() + Duration::from_secs(20);
        while Instant::now() < end && tracked < 8 {
            keypoints
                .drain(|k| {
                    frames += 1;
                    assert_eq!(k.object_count, 10);
                    let status = TrackingStatus::try_from(k.tracking).unwrap();
                    if status != TrackingStatus::Initialising && tracked < 8 {
                        tracked += 1;
                        for (i, p) in truth.iter().enumerate() {
                            if k.object_visible_mask & (1 << i) != 0 {
                                let d = ((k.object_points_m[i][0] - p[0]).powi(2)
                                    + (k.object_points_m[i][1] - p[1]).powi(2)
                                    + (k.object_points_m[i][2] - p[2]).powi(2))
                                .sqrt();
                                worst = worst.max(d);
                            }
                        }
                        assert!(
                            k.object_visible_mask.count_ones() >= 5,
                            "most points seen at the start: {:010b}",
                            k.object_visible_mask
                        );
                    }
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(tracked >= 8, "{frames} keypoint frames, {tracked} tracked");
        assert!(
            worst < 0.01,
            "object points at rest within 1 cm of the truth: worst {worst} m"
        );
        assert_eq!(
            wait_with_deadline(&mut launcher, Duration::from_secs(30)).code(),
            Some(0)
        );
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_bad_calibration_or_annotation_stops_the_tracker_naming_key_and_file() {
    let t = TestDeployment::new("trkerr");
    let cal = t.dir.join("cal.json");
    assert!(
        Command::new(bin("pp-sim"))
            .args(["calibration", "--out"])
            .arg(&cal)
            .status()
            .unwrap()
            .success()
    );
    let run = |calibration: &std::path::Path, annotation: &std::path::Path| {
        let config = t.write_config(&format!(
            "[tracker]\nobject_points = 10\ncalibration = \"{}\"\nannotation = \"{}\"\n",
            calibration.display(),
            annotation.display()
        ));
        let out = Command::new(bin("pp-tracker"))
            .arg("--config")
            .arg(&config)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let missing = t.dir.join("nowhere.json");
    let (code, err) = run(&missing, &missing);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("key `tracker.calibration`") && err.contains("nowhere.json: cannot read"),
        "{err}"
    );
    let (code, err) = run(&cal, &missing);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("key `tracker.annotation`") && err.contains("nowhere.json: cannot read"),
        "{err}"
    );
    let bad = t.dir.join("annotation.json");
    std::fs::write(&bad, r#"{"format":"pointpolicy-annotation","version":1,"task":"t","point_names":["a"],"views":[]}"#).unwrap();
    let (code, err) = run(&cal, &bad);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("annotation.json: field `views`: expected 2 views, found 0"),
        "{err}"
    );
}
