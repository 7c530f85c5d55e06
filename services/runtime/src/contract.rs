//! The wire contract as data, for clients in other languages: the Python package
//! (`python/pointpolicy`) builds its ctypes structures from `python/pointpolicy/contract.json`,
//! which this module writes, and checks them against it.
//!
//! One source: the layouts are those of [`shared_types::layout`] (with the fingerprints that
//! `layout.lock` records), the names those of [`shared_types::names`] and [`ipc`], the quality
//! of service that of [`Qos::of`]. A test keeps the committed file equal to what this module
//! writes, so a Rust change that the Python side has not seen fails on the Rust side; the Python
//! side refuses a file whose layouts do not match the structures it builds from them.

use serde_json::{Map, Value, json};
use shared_types::layout::{FrameLayout, all_frame_layouts, all_struct_layouts};
use shared_types::method;
use shared_types::names::Topic;
use shared_types::{
    ActionFrame, Frame, Heartbeat, KeypointFrame, RobotMode, RobotState, SafetyState,
    SafetyVerdict, ServiceId, ServiceState, StereoFrame, TargetCommand, TrackingStatus,
    VerdictReason,
};

use crate::ipc::Qos;

/// Where the Python package keeps the contract, from the workspace root.
pub const PYTHON_CONTRACT: &str = "python/pointpolicy/contract.json";

/// The frame type that travels on `topic` (the simulator's topics carry the pipeline's layouts).
pub fn frame_of(topic: Topic) -> &'static str {
    match topic {
        Topic::Stereo | Topic::SimStereo => "StereoFrame",
        Topic::RobotState | Topic::SimRobotState => "RobotState",
        Topic::Keypoints => "KeypointFrame",
        Topic::Action => "ActionFrame",
        Topic::Target | Topic::SimCommand => "TargetCommand",
        Topic::Verdict => "SafetyVerdict",
        Topic::Heartbeat => "Heartbeat",
    }
}

fn fields(l: &FrameLayout) -> Value {
    l.fields
        .iter()
        .map(|f| {
            json!({
                "name": f.name,
                "offset": f.offset,
                "size": f.size,
                // Rust's spelling with the module path dropped: `u64`, `[[f64; 3]; 9]`, `Pose`.
                "type": rust_type(f.type_name),
            })
        })
        .collect()
}

/// `core::any::type_name` without module paths (`[shared_types::frames::Pose; 2]` -> `[Pose; 2]`).
fn rust_type(full: &str) -> String {
    let mut out = String::with_capacity(full.len());
    let mut word = String::new();
    for c in full.chars() {
        if c.is_alphanumeric() || c == '_' || c == ':' {
            word.push(c);
        } else {
            out.push_str(word.rsplit("::").next().unwrap_or(&word));
            word.clear();
            out.push(c);
        }
    }
    out.push_str(word.rsplit("::").next().unwrap_or(&word));
    out
}

/// `(iceoryx2 type name, layout version)` of each frame.
fn type_names() -> Vec<(&'static str, &'static str, u32)> {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: `type_name` only returns a static string.
    unsafe {
        vec![
            (
                "StereoFrame",
                StereoFrame::type_name(),
                StereoFrame::LAYOUT_VERSION,
            ),
            (
                "RobotState",
                RobotState::type_name(),
                RobotState::LAYOUT_VERSION,
            ),
            (
                "KeypointFrame",
                KeypointFrame::type_name(),
                KeypointFrame::LAYOUT_VERSION,
            ),
            (
                "ActionFrame",
                ActionFrame::type_name(),
                ActionFrame::LAYOUT_VERSION,
            ),
            (
                "TargetCommand",
                TargetCommand::type_name(),
                TargetCommand::LAYOUT_VERSION,
            ),
            (
                "SafetyVerdict",
                SafetyVerdict::type_name(),
                SafetyVerdict::LAYOUT_VERSION,
            ),
            (
                "Heartbeat",
                Heartbeat::type_name(),
                Heartbeat::LAYOUT_VERSION,
            ),
        ]
    }
}

/// The values of a wire enum, found by asking its `TryFrom<u32>` (so a new variant is in).
fn wire_enum<E: TryFrom<u32> + core::fmt::Debug>() -> Value {
    let mut m = Map::new();
    for v in 0..64u32 {
        if let Ok(e) = E::try_from(v) {
            m.insert(format!("{e:?}"), json!(v));
        }
    }
    Value::Object(m)
}

/// The whole contract.
pub fn contract() -> Value {
    let mut structs = Map::new();
    for l in all_struct_layouts() {
        structs.insert(
            l.frame.to_owned(),
            json!({ "size": l.size, "align": l.align, "fields": fields(&l) }),
        );
    }
    let names = type_names();
    let mut frames = Map::new();
    for l in all_frame_layouts() {
        let (_, type_name, version) = names
            .iter()
            .find(|(f, _, _)| *f == l.frame)
            .expect("every frame has a type name");
        frames.insert(
            l.frame.to_owned(),
            json!({
                "type_name": type_name,
                "version": version,
                "size": l.size,
                "align": l.align,
                "fingerprint": format!("{:016x}", l.fingerprint()),
                "fields": fields(&l),
            }),
        );
    }
    let mut topics = Map::new();
    for t in Topic::ALL {
        let q = Qos::of(t);
        topics.insert(
            t.as_str().to_owned(),
            json!({
                "frame": frame_of(t),
                "max_publishers": q.max_publishers,
                "max_subscribers": q.max_subscribers,
                "buffer": q.buffer,
                "history": q.history,
                "max_nodes": q.max_nodes,
                "safe_overflow": true,
                "max_loaned_samples": crate::ipc::MAX_LOANED_SAMPLES,
                "event": {
                    "max_notifiers": q.event_notifiers(),
                    "max_listeners": q.event_listeners(),
                },
            }),
        );
    }
    let mut services = Map::new();
    for s in ServiceId::ALL {
        services.insert(s.as_str().to_owned(), json!(s as u32));
    }
    use shared_types::{
        command_flags as c, gateway_faults as g, policy_faults as p, robot_errors as r,
        view_flags as v,
    };
    json!({
        "about": "The Point Policy wire contract, written by pp_runtime::contract \
                  (POINTPOLICY_WRITE_CONTRACT=1 cargo test -p pp_runtime contract). Do not edit.",
        "service_name": "pointpolicy/{deployment}/{topic}",
        // How a frame's `mac` field is made (crate::auth): a client that publishes a
        // heartbeat signs it so.
        "mac": {
            "algorithm": "HMAC-SHA256",
            "bytes": std::mem::size_of::<shared_types::Mac>(),
            "covers": "every byte of the frame before its mac field",
            "key_file": "{service}.key",
            "key_bytes": crate::auth::KEY_LEN,
        },
        "file_prefix": "pp_{deployment}_",
        "constants": {
            "ROBOT_POINTS": method::ROBOT_POINTS,
            "MAX_OBJECT_POINTS": method::MAX_OBJECT_POINTS,
            "HISTORY_LEN": method::HISTORY_LEN,
            "CHUNK_LEN": method::CHUNK_LEN,
            "IMAGE_WIDTH": method::IMAGE_WIDTH,
            "IMAGE_HEIGHT": method::IMAGE_HEIGHT,
            "VIEWS": method::VIEWS,
            "NO_CYCLE": shared_types::NO_CYCLE,
        },
        "structs": structs,
        "frames": frames,
        "topics": topics,
        "services": services,
        "enums": {
            "RobotMode": wire_enum::<RobotMode>(),
            "TrackingStatus": wire_enum::<TrackingStatus>(),
            "SafetyState": wire_enum::<SafetyState>(),
            "VerdictReason": wire_enum::<VerdictReason>(),
            "ServiceState": wire_enum::<ServiceState>(),
        },
        "flags": {
            "view_flags": { "DROPPED": v::DROPPED, "FROZEN": v::FROZEN, "LATE": v::LATE },
            "robot_errors": {
                "REFLEX": r::REFLEX,
                "COMMUNICATION_CONSTRAINT": r::COMMUNICATION_CONSTRAINT,
                "CONNECTION_LOST": r::CONNECTION_LOST,
                "MOTION_LIMIT": r::MOTION_LIMIT,
                "GRIPPER": r::GRIPPER,
            },
            "command_flags": {
                "CLAMPED_WORKSPACE": c::CLAMPED_WORKSPACE,
                "CLAMPED_TRANSLATION_STEP": c::CLAMPED_TRANSLATION_STEP,
                "CLAMPED_ROTATION_STEP": c::CLAMPED_ROTATION_STEP,
                "GRIPPER_DEBOUNCED": c::GRIPPER_DEBOUNCED,
                "GRIPPER_WAIT": c::GRIPPER_WAIT,
                "CLAMPED_NEAR_ARM": c::CLAMPED_NEAR_ARM,
                "REJECTED": c::REJECTED,
                "REJECTED_NON_FINITE": c::REJECTED_NON_FINITE,
                "REJECTED_STALE": c::REJECTED_STALE,
                "REJECTED_OUT_OF_ORDER": c::REJECTED_OUT_OF_ORDER,
                "REJECTED_NOT_RUNNING": c::REJECTED_NOT_RUNNING,
                "REJECTED_OUTSIDE": c::REJECTED_OUTSIDE,
                "SIM_HOLD_HERE": c::SIM_HOLD_HERE,
            },
            "policy_faults": {
                "NON_FINITE": p::NON_FINITE,
                "OUT_OF_RANGE": p::OUT_OF_RANGE,
                "OBJECT_POINTS": p::OBJECT_POINTS,
                "INFERENCE": p::INFERENCE,
            },
            "gateway_faults": {
                "PEER_SILENT": g::PEER_SILENT,
            },
        },
    })
}

/// The contract as the committed file holds it.
pub fn contract_text() -> String {
    let mut s = serde_json::to_string_pretty(&contract()).expect("the contract is JSON");
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn module_paths_are_dropped_from_type_names() {
        assert_eq!(rust_type("u64"), "u64");
        assert_eq!(rust_type("[[f64; 3]; 9]"), "[[f64; 3]; 9]");
        assert_eq!(rust_type("shared_types::frames::Pose"), "Pose");
        assert_eq!(rust_type("[shared_types::frames::Pose; 2]"), "[Pose; 2]");
    }

    #[test]
    fn the_python_contract_is_current() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(PYTHON_CONTRACT);
        let now = contract_text();
        if std::env::var_os("POINTPOLICY_WRITE_CONTRACT").is_some() {
            std::fs::write(&path, &now).expect("write the contract");
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == now,
            "{} is not the wire contract of this build: the frames, topics or QoS changed. \
             Write it again (POINTPOLICY_WRITE_CONTRACT=1 cargo test -p pp_runtime contract), \
             then update the Python side where it uses what changed",
            path.display()
        );
    }

    #[test]
    fn every_topic_names_a_frame_of_the_contract() {
        let c = contract();
        for (topic, t) in c["topics"].as_object().unwrap() {
            let frame = t["frame"].as_str().unwrap();
            assert!(c["frames"].get(frame).is_some(), "{topic}: {frame}");
        }
        assert_eq!(c["enums"]["SafetyState"]["Stop"], 2);
        assert_eq!(c["enums"]["VerdictReason"].as_object().unwrap().len(), 12);
    }
}
