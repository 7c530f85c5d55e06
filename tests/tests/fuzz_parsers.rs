//! The parsers of what users bring, under the mutation fuzzer (`pp_system_tests::fuzz`):
//! configuration (every service's section), calibration (the project's and the reference's
//! exports), annotation, `.npz` and `.npy`, recordings (MCAP), model cards and statistics,
//! hand landmarks, target scripts, board files, the local server's requests and the Stop
//! latch's record. Each returns an error for a bad input and never panics (the release build
//! checks overflows). CI runs 20 000 inputs per parser (5 000 of the recording); the long run
//! is `PP_FUZZ_ITERATIONS=1000000 cargo nextest run --release --profile fuzz -p
//! pp_system_tests --test fuzz_parsers` (docs/benchmarks.md has its figures).

use std::path::Path;

use pp_geometry::calibration::Calibration;
use pp_runtime::config::ConfigFile;
use pp_system_tests::fuzz::{corpus, fuzz, iterations};

const CI_INPUTS: u64 = 20_000;

/// Every seed is accepted as it is: the corpus is valid, so mutations start from inputs that
/// reach the parsers' deep checks.
fn seeds_parse(seeds: &[Vec<u8>], parse: impl Fn(&[u8]) -> bool) {
    for (i, s) in seeds.iter().enumerate() {
        assert!(parse(s), "seed {i} is not accepted");
    }
}

/// The configuration's deployment and every service's section, each tried whether or not the
/// others failed (each must fail cleanly); the first error, if any.
fn config_check(bytes: &[u8]) -> Result<(), String> {
    let text = std::str::from_utf8(bytes).map_err(|e| e.to_string())?;
    let f = ConfigFile::parse(Path::new("fuzz.toml"), text).map_err(|e| e.to_string())?;
    let results = [
        f.deployment().map(drop),
        f.section::<pp_camera::CameraConfig>("camera").map(drop),
        f.section::<pp_tracker::TrackerConfig>("tracker").map(drop),
        f.section::<pp_policy::PolicyConfig>("policy").map(drop),
        f.section::<pp_safety::EnvelopeConfig>("envelope").map(drop),
        f.section::<pp_controller::ControllerConfig>("controller")
            .map(drop),
        f.section::<pp_franka_bridge::BridgeConfig>("franka-bridge")
            .map(drop),
        f.section::<pp_watchdog::WatchdogConfig>("watchdog")
            .map(drop),
        f.section::<pp_launcher::config::LauncherConfig>("launcher")
            .map(drop),
    ];
    // The simulator's section has required keys: only a simulator deployment has one.
    let has_sim = text
        .parse::<toml::Table>()
        .is_ok_and(|t| t.contains_key("sim"));
    if has_sim {
        f.section::<pp_sim::config::SimConfig>("sim")
            .map_err(|e| e.to_string())?;
    }
    results
        .into_iter()
        .collect::<Result<Vec<()>, _>>()
        .map(drop)
        .map_err(|e| e.to_string())
}

fn config_parses(bytes: &[u8]) -> bool {
    config_check(bytes).is_ok()
}

#[test]
fn configuration_parser_never_panics() {
    let seeds = corpus("config");
    for (i, s) in seeds.iter().enumerate() {
        config_check(s).unwrap_or_else(|e| panic!("seed {i}: {e}"));
    }
    fuzz("config", &seeds, iterations(CI_INPUTS), config_parses);
}

#[test]
fn calibration_parsers_never_panic() {
    let seeds = corpus("calibration");
    let parse = |b: &[u8]| Calibration::parse(Path::new("fuzz.json"), b).is_ok();
    seeds_parse(&seeds, parse);
    fuzz("calibration", &seeds, iterations(CI_INPUTS), parse);

    let seeds = corpus("reference_calibration");
    // The format follows the extension: each seed under both.
    let parse = |b: &[u8]| {
        let npz = Calibration::parse_reference(Path::new("fuzz.npz"), b).is_ok();
        let json = Calibration::parse_reference(Path::new("fuzz.json"), b).is_ok();
        npz || json
    };
    seeds_parse(&seeds, parse);
    fuzz(
        "reference_calibration",
        &seeds,
        iterations(CI_INPUTS),
        parse,
    );
}

#[test]
fn annotation_parser_never_panics() {
    let seeds = corpus("annotation");
    // Its images are not beside the corpus: every input ends in an error, some at the last
    // check (the image file), past every field's.
    let at_images = |b: &[u8]| {
        pp_tracker::annotation::Annotation::parse(Path::new("/nonexistent/annotation.json"), b)
            .is_err_and(|e| e.field.ends_with(".image"))
    };
    seeds_parse(&seeds, at_images);
    fuzz("annotation", &seeds, iterations(CI_INPUTS), at_images);
}

#[test]
fn npz_and_npy_readers_never_panic() {
    let seeds = corpus("npz");
    let parse = |b: &[u8]| pp_geometry::npz::read_npz(b).is_ok();
    seeds_parse(&seeds, parse);
    fuzz("npz", &seeds, iterations(CI_INPUTS), parse);

    let seeds = corpus("npy");
    let parse = |b: &[u8]| pp_geometry::npz::parse_npy(b).is_ok();
    seeds_parse(&seeds, parse);
    fuzz("npy", &seeds, iterations(CI_INPUTS), parse);
}

/// A recording as the recorder writes it (its own writer: chunked, LZ4), small: three stereo
/// frames of flat views, their key points, robot states and heartbeats.
fn recording_seed() -> Vec<u8> {
    use pp_recorder::writer::{Record, Writer};
    use shared_types::{Heartbeat, KeypointFrame, RobotState, StereoFrame};
    let dir = std::env::temp_dir().join(format!("pp-fuzz-mcap-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg: pp_recorder::config::RecorderConfig = toml::from_str(&format!(
        "folder = \"{}\"\nchunk_kb = 16\njpeg_quality = 1\n",
        dir.display()
    ))
    .expect("a recorder section");
    let (writer, handoff) = Writer::start(&cfg, "seed").expect("the recorder's writer");
    let mut frame: Box<StereoFrame> = shared_types::zeroed_box();
    for i in 1..=3u64 {
        let t = 1_000_000_000 * i;
        let mut s: RobotState = shared_types::zeroed();
        (s.seq, s.t_ns, s.ee_pose.orientation_xyzw) = (i, t, [1.0, 0.0, 0.0, 0.0]);
        handoff.record(Record::Robot(s));
        frame.header.frame_seq = i;
        frame.header.cycle_id = i;
        frame.header.stamps.t_capture_ns = [t; 2];
        frame.images[0].fill(40 * i as u8);
        handoff.image(&frame);
        let mut kp: KeypointFrame = shared_types::zeroed();
        (kp.cycle_id, kp.frame_seq, kp.object_count) = (i, i, 2);
        kp.stamps = frame.header.stamps;
        handoff.record(Record::Keypoints(kp));
        let mut h: Heartbeat = unsafe { std::mem::zeroed() };
        (h.seq, h.t_ns, h.service) = (i, t, 1);
        handoff.record(Record::Heartbeat(h));
        // The writer takes one stereo frame at a time from its pool of three.
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    drop(handoff);
    writer.finish();
    let file = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a recording");
    let bytes = std::fs::read(&file).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    bytes
}

#[test]
fn the_recording_reader_never_panics() {
    let seed = recording_seed();
    let path = Path::new("fuzz.mcap");
    let run = pp_recorder::replay::RecordedRun::parse(path, &seed).expect("the seed reads");
    assert_eq!(
        (run.frames.len(), run.robot.len(), run.tracked.len()),
        (3, 3, 3),
        "the seed holds what was written"
    );
    let parse = |b: &[u8]| pp_recorder::replay::RecordedRun::parse(path, b).is_ok();
    fuzz("recording", &[seed], iterations(CI_INPUTS / 4), parse);
}

fn model_files(extension: &str) -> Vec<Vec<u8>> {
    ["bread_on_plate", "bottle_upright", "close_drawer"]
        .iter()
        .map(|task| {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../models")
                .join(task)
                .join(format!("{task}.{extension}"));
            std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        })
        .collect()
}

#[test]
fn model_card_and_statistics_parsers_never_panic() {
    let seeds = model_files("card.json");
    let parse = |b: &[u8]| pp_policy::card::ModelCard::parse(b).is_ok();
    seeds_parse(&seeds, parse);
    fuzz("card", &seeds, iterations(CI_INPUTS), parse);

    let seeds = model_files("stats.json");
    let parse = |b: &[u8]| {
        pp_geometry::normalize::NormStats::parse(Path::new("fuzz.stats.json"), b).is_ok()
    };
    seeds_parse(&seeds, parse);
    fuzz("stats", &seeds, iterations(CI_INPUTS), parse);
}

#[test]
fn landmark_and_target_parsers_never_panic() {
    let seeds = corpus("landmarks");
    let parse = |b: &[u8]| {
        pp_demos::hands::recorded::parse(
            Path::new("landmarks.json"),
            b,
            "bread_on_plate",
            ["cam_left", "cam_right"],
            3,
        )
        .is_ok()
    };
    seeds_parse(&seeds, parse);
    fuzz("landmarks", &seeds, iterations(CI_INPUTS), parse);

    let seeds = corpus("targets");
    let parse = |b: &[u8]| {
        std::str::from_utf8(b)
            .is_ok_and(|t| pp_sim::script::parse_targets(Path::new("targets.csv"), t).is_ok())
    };
    seeds_parse(&seeds, parse);
    fuzz("targets", &seeds, iterations(CI_INPUTS), parse);
}

#[test]
fn board_parsers_never_panic() {
    use pp_geometry::board::ArucoBoard;
    use pp_geometry::charuco::CharucoBoard;
    let aruco = vec![serde_json::to_vec_pretty(&pp_sim::board::board()).unwrap()];
    let parse = |b: &[u8]| ArucoBoard::parse(Path::new("board.json"), b).is_ok();
    seeds_parse(&aruco, parse);
    fuzz("aruco_board", &aruco, iterations(CI_INPUTS), parse);

    let charuco = vec![serde_json::to_vec_pretty(&pp_sim::charuco::board()).unwrap()];
    let parse = |b: &[u8]| CharucoBoard::parse(Path::new("charuco.json"), b).is_ok();
    seeds_parse(&charuco, parse);
    fuzz("charuco_board", &charuco, iterations(CI_INPUTS), parse);
}

#[test]
fn the_local_servers_request_reader_never_panics_and_bounds_the_head() {
    use pp_cell::local_server::{MAX_HEAD_BYTES, parse_request};
    let seeds = corpus("http");
    let parse = |b: &[u8]| matches!(parse_request(b), Ok(Ok(_)));
    seeds_parse(&seeds, parse);
    fuzz("http", &seeds, iterations(CI_INPUTS), parse);
    // A line without its end is read no further than the head's bound.
    let mut endless = b"GET /".to_vec();
    endless.resize(64 * MAX_HEAD_BYTES, b'a');
    assert!(matches!(parse_request(&endless[..]), Ok(Err((431, _)))));
}

#[test]
fn the_stop_latchs_record_reader_never_panics_and_clears_only_on_a_whole_record() {
    use pp_runtime::latch::{Latch, Operator, StopLatch, StopRecord};
    let dir = std::env::temp_dir().join(format!("pp-fuzz-latch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let latch = StopLatch::in_dir(&dir);
    let mut seeds = Vec::new();
    latch.install("fuzz").unwrap();
    seeds.push(std::fs::read(latch.path()).unwrap());
    latch
        .latch(&StopRecord {
            reason: "BridgeFault".into(),
            source: Some("franka-bridge".into()),
            cycle_id: 42,
            unix_s: 1.7e9,
            by: "franka-bridge".into(),
        })
        .unwrap();
    seeds.push(std::fs::read(latch.path()).unwrap());
    latch
        .reset(&Operator {
            name: "operator".into(),
            uid: 1000,
            login_uid: Some(1000),
        })
        .unwrap();
    seeds.push(std::fs::read(latch.path()).unwrap());
    let _ = std::fs::remove_dir_all(&dir);
    let path = Path::new("stop-latch.json");
    let clear = |b: &[u8]| matches!(StopLatch::parse(path, b), Latch::Clear { .. });
    assert_eq!(
        seeds.iter().map(|s| clear(s)).collect::<Vec<_>>(),
        [true, false, true]
    );
    let accepted = fuzz("latch", &seeds, iterations(CI_INPUTS), |b| {
        let is_clear = clear(b);
        if is_clear {
            // Clear only from a whole record whose state is not a Stop.
            let v: serde_json::Value = serde_json::from_slice(b).expect("a Clear from JSON");
            assert!(
                matches!(v["state"].as_str(), Some("installed" | "reset")),
                "{v}"
            );
        }
        is_clear
    });
    assert!(accepted > 0);
}
