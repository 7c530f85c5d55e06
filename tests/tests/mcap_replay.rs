//! Replay (`[camera] backend = "mcap"`): a simulator run recorded losslessly (PNG views), then
//! played back through the tracker alone, the recording's robot states standing in for the arm.
//! The replayed tracker must find the object points the live one found, frame by frame.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use common::{report_service as service, run_deployment, sim_deployment};
use pp_recorder::replay::RecordedRun;
use pp_runtime::testing::TestDeployment;

fn only_recording(folder: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(folder)
        .unwrap_or_else(|e| panic!("{}: {e}", folder.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "one file (no rotation): {files:?}");
    files.into_iter().next().unwrap()
}

/// Object points and visibility mask per tracked frame, by (camera epoch, frame sequence).
type PointsByFrame = HashMap<(u64, u64), (Vec<[f64; 3]>, u32)>;

/// Object points per tracked frame, named by (camera epoch, frame sequence).
fn tracked_points(run: &RecordedRun) -> PointsByFrame {
    run.tracked
        .iter()
        .map(|c| {
            (
                (c.stamps.cycle_epoch, c.frame_seq),
                (c.object_points_m.clone(), c.object_visible_mask),
            )
        })
        .collect()
}

#[test]
fn a_lossless_recording_replayed_through_the_tracker_gives_the_live_object_points() {
    let live = TestDeployment::new("rpl");
    let config = sim_deployment(&live, |table| {
        let recorder = table["recorder"].as_table_mut().unwrap();
        recorder.insert("image_format".into(), "png".into());
        recorder.insert("rotate_mb".into(), 100_000.0.into());
    });
    let (stdout, r) = run_deployment(&live, &config, 14);
    assert_eq!(
        service(&r, "recorder")["rejected"],
        0,
        "no view dropped: {stdout}"
    );
    let recording = only_recording(&live.dir.join("recordings"));
    let recorded = RecordedRun::read(&recording).unwrap();
    assert!(recorded.truncated.is_none(), "{:?}", recorded.truncated);
    assert_eq!(recorded.incomplete, 0);
    let live_points = tracked_points(&recorded);
    assert!(
        live_points.len() >= 20,
        "{} tracked frames live\n{stdout}",
        live_points.len()
    );

    // Only the tracker and the replaying camera (and a recorder for what it finds): no
    // simulator, no bridge; the run ends when the recording does.
    let replay = TestDeployment::new("rpl2");
    let reference = live.dir.join("reference");
    let config = sim_deployment(&replay, |table| {
        let launcher = table["launcher"].as_table_mut().unwrap();
        launcher.insert(
            "services".into(),
            toml::Value::try_from(["recorder", "tracker", "camera"]).unwrap(),
        );
        launcher.insert("until_exits".into(), "camera".into());
        let path = |p: PathBuf| toml::Value::from(p.to_string_lossy().into_owned());
        let tracker = table["tracker"].as_table_mut().unwrap();
        tracker.insert(
            "calibration".into(),
            path(reference.join("calibration.json")),
        );
        tracker.insert(
            "annotation".into(),
            path(reference.join("bread_on_plate/reference/annotation.json")),
        );
        let camera: toml::Table = format!(
            "backend = \"mcap\"\nfps = 30.0\n[mcap]\npath = {:?}\nframes = \"tracked\"\n",
            recording.to_string_lossy()
        )
        .parse()
        .unwrap();
        table.insert("camera".into(), camera.into());
    });
    let (stdout, r) = run_deployment(&replay, &config, 90);
    let camera = service(&r, "camera");
    assert_eq!(
        camera["exit"], "exit 0",
        "the replay ends by itself: {stdout}"
    );
    assert_eq!(
        camera["late"], 0,
        "every frame answered by the tracker: {camera}"
    );
    assert_eq!(camera["rejected"], 0, "{camera}");
    // Every frame the live tracker saw, and the recording holds, is replayed; the run's end
    // may cut the last one (its cycle recorded, its frame not: the recorder stops first).
    let replayable = recorded.frames.iter().filter(|f| f.tracked).count();
    assert!(
        replayable <= live_points.len() && live_points.len() - replayable <= 1,
        "{} tracked frames, {replayable} of them recorded",
        live_points.len()
    );
    assert_eq!(
        camera["handled"].as_u64().unwrap() as usize,
        replayable,
        "every recorded frame the live tracker saw is replayed: {camera}"
    );

    let replayed = RecordedRun::read(&only_recording(&replay.dir.join("recordings"))).unwrap();
    let replayed_points = tracked_points(&replayed);
    assert_eq!(replayed_points.len(), live_points.len(), "{stdout}");
    let mut worst = (0.0f64, (0, 0));
    let mut seen = 0usize;
    for (name, (points, mask)) in &live_points {
        let (again, mask_again) = replayed_points
            .get(name)
            .unwrap_or_else(|| panic!("frame {name:?} has no replayed points"));
        assert_eq!(points.len(), 10, "the bread's and the plate's points");
        assert_eq!(again.len(), points.len(), "frame {name:?}");
        assert_eq!(mask_again, mask, "frame {name:?}: which points were seen");
        seen += mask.count_ones() as usize;
        for (a, b) in points.iter().zip(again) {
            let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            if d > worst.0 {
                worst = (d, *name);
            }
        }
    }
    assert!(
        seen >= 5 * live_points.len(),
        "the objects were tracked, not lost ({seen} points seen)"
    );
    println!(
        "{} frames replayed; largest object point difference {:.2e} m (frame {:?})",
        live_points.len(),
        worst.0,
        worst.1
    );
    assert!(
        worst.0 <= 1e-3,
        "replayed points {:.2e} m from the live ones at frame {:?}",
        worst.0,
        worst.1
    );
}
