//! Wrong models, as a user might configure them: another object count or token shape, the
//! statistics missing or of another model, a card of another task: each refused at start-up
//! naming the file and what differs. At run time an observation without the object points the
//! model needs, or a model output that is not finite, is a fault and never an action.

mod common;

use pp_policy::onnx::OnnxPolicy;
use pp_policy::{PolicyBackend, PolicyFault, act_on};
use shared_types::{ActionFrame, KeypointFrame, TrackingStatus};

fn refused(cfg: &pp_policy::onnx::OnnxPolicyConfig, names: &std::path::Path, says: &str) {
    let e = match OnnxPolicy::load(cfg) {
        Ok(_) => panic!("loaded {}", cfg.model.display()),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains(&names.display().to_string()),
        "names {}: {e}",
        names.display()
    );
    assert!(e.contains(says), "says {says:?}: {e}");
    assert_eq!(e.lines().count(), 1, "one line: {e}");
}

#[test]
fn another_object_count_is_refused_naming_the_card() {
    let model = common::tiny_model("datasets/close_drawer.npz");
    let mut cfg = common::config(&model);
    cfg.object_points = 10;
    refused(
        &cfg,
        &model.with_extension("card.json"),
        "the model takes 6 object points",
    );
}

#[test]
fn a_model_of_another_shape_than_its_card_is_refused() {
    let drawer = common::tiny_model("datasets/close_drawer.npz");
    let dir = common::scratch("shape");
    let model = common::copy_model(&drawer, &dir);
    // A card saying 10 object points beside a model that takes 6.
    let card = std::fs::read_to_string(model.with_extension("card.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&card).unwrap();
    v["object_points"] = serde_json::json!((0..10).map(|i| format!("p{i}")).collect::<Vec<_>>());
    v["tokens"] = serde_json::json!(20);
    std::fs::write(model.with_extension("card.json"), v.to_string()).unwrap();
    let mut cfg = common::config(&model);
    cfg.object_points = 10;
    refused(
        &cfg,
        &model,
        "tokens is [-1, 16, 30]; 10 object points need [batch, 20, 30]",
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn missing_statistics_are_refused_naming_the_file() {
    let dir = common::scratch("no-stats");
    let model = common::copy_model(&common::tiny_model("datasets/close_drawer.npz"), &dir);
    std::fs::remove_file(model.with_extension("stats.json")).unwrap();
    refused(
        &common::config(&model),
        &model.with_extension("stats.json"),
        "cannot read",
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn statistics_of_another_model_are_refused() {
    let dir = common::scratch("other-stats");
    let model = common::copy_model(&common::tiny_model("datasets/close_drawer.npz"), &dir);
    let stats = model.with_extension("stats.json");
    let text = std::fs::read_to_string(&stats).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["max_m"][2] = serde_json::json!(v["max_m"][2].as_f64().unwrap() + 0.1);
    std::fs::write(&stats, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    refused(
        &common::config(&model),
        &stats,
        "not the statistics the model was trained with",
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_model_file_other_than_the_one_its_card_pins_is_refused() {
    // The same card beside another model of the same shape (another dataset's): refused, as
    // is a card that pins no file.
    let dir = common::scratch("swapped");
    let model = common::copy_model(&common::tiny_model("datasets/close_drawer.npz"), &dir);
    let card = std::fs::read_to_string(model.with_extension("card.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&card).unwrap();
    v["files"]["onnx_sha256"] = serde_json::json!("0".repeat(64));
    std::fs::write(model.with_extension("card.json"), v.to_string()).unwrap();
    refused(
        &common::config(&model),
        &model,
        "not the model its card describes",
    );
    v["files"].as_object_mut().unwrap().remove("onnx_sha256");
    std::fs::write(model.with_extension("card.json"), v.to_string()).unwrap();
    refused(
        &common::config(&model),
        &model.with_extension("card.json"),
        "onnx_sha256",
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_model_of_another_task_is_refused() {
    let model = common::tiny_model("datasets/close_drawer.npz");
    let mut cfg = common::config(&model);
    cfg.task = Some("bread_on_plate".into());
    refused(
        &cfg,
        &model.with_extension("card.json"),
        "the model is of \"close_drawer\"",
    );
}

/// A cycle frame of the fixture's first frame, as the tracker would publish it.
fn observation(model: &std::path::Path) -> KeypointFrame {
    let fx = common::fixture(model);
    // SAFETY: KeypointFrame is plain data (integers and floats): all zeros is a valid value.
    let mut obs: KeypointFrame = unsafe { std::mem::zeroed() };
    obs.cycle_id = 5;
    for p in 0..9 {
        for a in 0..3 {
            obs.robot_points_m[p][a] = fx["frames_robot"].data[p * 3 + a];
        }
    }
    let n = fx["frames_objects"].shape[1];
    for p in 0..n {
        for a in 0..3 {
            obs.object_points_m[p][a] = fx["frames_objects"].data[p * 3 + a];
        }
    }
    obs.object_count = n as u32;
    obs.object_visible_mask = (1 << n) - 1;
    obs.tracking = TrackingStatus::Ok as u32;
    obs
}

#[test]
fn missing_object_points_and_a_non_finite_output_are_faults_without_an_action() {
    let model = common::tiny_model("datasets/close_drawer.npz");
    let mut policy = common::load(&model);
    // SAFETY: ActionFrame is plain data: all zeros is a valid value.
    let mut action: ActionFrame = unsafe { std::mem::zeroed() };
    let good = observation(&model);
    assert_eq!(act_on(&mut policy, &good, &mut action), Ok(()));
    assert_eq!(action.cycle_id, 5);
    assert!(action.target_pose.position_m.iter().all(|v| v.is_finite()));

    let mut lost = good;
    lost.tracking = TrackingStatus::Lost as u32;
    let mut untouched: ActionFrame = unsafe { std::mem::zeroed() };
    assert_eq!(
        act_on(&mut policy, &lost, &mut untouched),
        Err(PolicyFault::ObjectPoints)
    );
    let mut fewer = good;
    fewer.object_count = 5;
    assert_eq!(
        act_on(&mut policy, &fewer, &mut untouched),
        Err(PolicyFault::ObjectPoints)
    );
    // A point gone NaN upstream makes the network's output NaN: a fault, no target.
    let mut nan = good;
    nan.object_points_m[2][1] = f64::NAN;
    policy.reset();
    assert_eq!(
        act_on(&mut policy, &nan, &mut untouched),
        Err(PolicyFault::NonFinite)
    );
    assert_eq!(untouched.cycle_id, 0, "a faulted cycle fills no action");
    assert_eq!(
        PolicyFault::NonFinite.code(),
        shared_types::policy_faults::NON_FINITE
    );
}

/// Without ONNX Runtime's library the service stops at start-up with one line saying so, where
/// ort itself would panic with a backtrace.
#[test]
fn a_missing_onnx_runtime_library_is_one_line_and_exit_2() {
    for (value, says) in [
        (None, "ORT_DYLIB_PATH is not set"),
        (Some("/nonexistent/libonnxruntime.so"), "no such file"),
    ] {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_pp-policy"));
        cmd.current_dir(common::repo())
            .args(["--config", "deploy/config/sim.toml"]);
        match value {
            None => cmd.env_remove("ORT_DYLIB_PATH"),
            Some(v) => cmd.env("ORT_DYLIB_PATH", v),
        };
        let o = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(says), "says {says:?}: {err}");
        assert!(
            err.contains("deploy/config/sim.toml"),
            "names the file: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    }
}
