//! The Python API (`python/pointpolicy`): frames cross between Rust and Python processes with
//! the same values, a contract whose layout changed is refused by the Python side, and a policy
//! written in Python drives the simulator deployment through `pp-policy`'s `python` backend; a
//! Python process that writes verdicts, targets and heartbeats of its own moves nothing.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{report_service, run_deployment, sim_deployment};
use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use shared_types::{ActionFrame, KeypointFrame, TrackingStatus};

fn python() -> PathBuf {
    let p = std::env::var_os("POINTPOLICY_PYTHON")
        .map(PathBuf::from)
        .expect("POINTPOLICY_PYTHON: source scripts/env.sh (scripts/setup.sh installs the venv)");
    assert!(p.exists(), "{} missing: run scripts/setup.sh", p.display());
    p
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run_python(script: &str, args: &[&str]) -> Output {
    Command::new(python())
        .arg("-c")
        .arg(script)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn keypoint_frame(cycle: u64) -> KeypointFrame {
    let mut f: KeypointFrame = unsafe { core::mem::zeroed() };
    f.cycle_id = cycle;
    f.epoch = 77;
    f.frame_seq = cycle * 2;
    f.stamps.t_capture_ns = [1_000, 1_001];
    f.stamps.t_tracked_ns = 5_000;
    f.stamps.episode = 4;
    for (i, p) in f.robot_points_m.iter_mut().enumerate() {
        *p = [0.4 + i as f64 * 0.01, -0.1, 0.3 - i as f64 * 1e-3];
    }
    f.object_count = 3;
    f.object_points_m[2] = [0.55, 0.125, 0.0625];
    f.object_visible_mask = 0b101;
    f.tracking = TrackingStatus::Degraded as u32;
    f.gripper_closed = 1;
    f
}

#[test]
fn rust_frames_read_in_python_have_the_rust_values() {
    let t = TestDeployment::new("pyecho");
    let config = t.write_config("");
    let ipc = Ipc::open(&t.deployment(), "rust-side").unwrap();
    let out = ipc.publisher::<KeypointFrame>().unwrap();
    let mut echo = Command::new(python())
        .args([
            "-m",
            "pointpolicy",
            "echo",
            "keypoints",
            "--count",
            "1",
            "--config",
        ])
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Keypoints keep no history: publish until the Python subscriber has taken one.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut cycle = 0;
    while echo.try_wait().unwrap().is_none() {
        assert!(
            Instant::now() < deadline,
            "pointpolicy echo received nothing"
        );
        cycle += 1;
        out.publish(&keypoint_frame(cycle)).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = echo.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let line = String::from_utf8_lossy(&o.stdout);
    let v: serde_json::Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
    let sent = keypoint_frame(v["cycle_id"].as_u64().unwrap());
    assert!(v["cycle_id"].as_u64().unwrap() >= 1);
    assert_eq!(v["epoch"], 77);
    assert_eq!(v["frame_seq"], sent.frame_seq);
    assert_eq!(v["stamps.t_capture_ns"], serde_json::json!([1000, 1001]));
    assert_eq!(v["stamps.episode"], 4);
    // Within serde_json's float parsing (not round-trip exact by default): Python prints
    // the shortest repr that gives its double back.
    let robot: Vec<[f64; 3]> = serde_json::from_value(v["robot_points_m"].clone()).unwrap();
    for (got, want) in robot.iter().zip(&sent.robot_points_m) {
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-15, "{robot:?}");
        }
    }
    assert_eq!(
        v["object_points_m"][2],
        serde_json::json!([0.55, 0.125, 0.0625])
    );
    assert_eq!(v["object_visible_mask"], 5);
    assert_eq!(v["tracking"], TrackingStatus::Degraded as u32);
    assert_eq!(v["gripper_closed"], 1);

    // `pointpolicy save`: a few frames to numpy, every field a stacked array.
    let npz = t.dir.join("keypoints.npz");
    let mut save = Command::new(python())
        .args([
            "-m",
            "pointpolicy",
            "save",
            "keypoints",
            "--count",
            "3",
            "--seconds",
            "20",
            "--out",
        ])
        .arg(&npz)
        .arg("--config")
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    while save.try_wait().unwrap().is_none() {
        assert!(
            Instant::now() < deadline + Duration::from_secs(20),
            "pointpolicy save hangs"
        );
        cycle += 1;
        out.publish(&keypoint_frame(cycle)).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = save.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let o = run_python(
        "import sys, numpy as np; d = np.load(sys.argv[1]); \
         print(d['robot_points_m'].shape, d['stamps.episode'].tolist(), \
         bool(np.all(np.diff(d['cycle_id']) > 0)))",
        &[npz.to_str().unwrap()],
    );
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        "(3, 9, 3) [4, 4, 4] True",
        "{}",
        text(&o)
    );
}

/// A Python publisher's ActionFrame, written in place, arrives in Rust as written.
#[test]
fn python_frames_read_in_rust_have_the_python_values() {
    let t = TestDeployment::new("pypub");
    let config = t.write_config("");
    let ipc = Ipc::open(&t.deployment(), "rust-side").unwrap();
    let actions = ipc.subscriber::<ActionFrame>().unwrap();
    let script = r#"
import sys, time
from pointpolicy import Deployment, Ipc
d = Deployment.read(sys.argv[1])
ipc = Ipc(d, "python-side")
out = ipc.publisher("action")
def fill(a):
    a.cycle_id = 42
    a.epoch = 9
    a.stamps.t_action_ns = 123456789
    a.target_pose.np("position_m")[:] = [0.5, -0.25, 0.125]
    a.target_pose.np("orientation_xyzw")[:] = [1.0, 0.0, 0.0, 0.0]
    a.gripper_close = 1
    a._reserved = 0
    a.np("chunk_robot_points_m")[:] = 0.0
    a.np("chunk_robot_points_m")[19, 8] = [1.5, 2.5, 3.5]
    a.np("chunk_gripper")[:] = -1.0
for _ in range(200):
    out.publish_in_place(fill)
    time.sleep(0.05)
"#;
    let mut child = Command::new(python())
        .arg("-c")
        .arg(script)
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut got = None;
    while got.is_none() && Instant::now() < deadline {
        actions.drain(|a| got = Some(*a)).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let o = child.wait_with_output().unwrap();
    let a = got.unwrap_or_else(|| panic!("no ActionFrame from Python\n{}", text(&o)));
    assert_eq!(a.cycle_id, 42);
    assert_eq!(a.epoch, 9);
    assert_eq!(a.stamps.t_action_ns, 123_456_789);
    assert_eq!(a.target_pose.position_m, [0.5, -0.25, 0.125]);
    assert_eq!(a.target_pose.orientation_xyzw, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(a.gripper_close, 1);
    assert_eq!(a.chunk_robot_points_m[19][8], [1.5, 2.5, 3.5]);
    assert_eq!(a.chunk_robot_points_m[0][0], [0.0; 3]);
    assert_eq!(a.chunk_gripper, [-1.0; 20]);
}

/// The committed contract, with KeypointFrame changed in a scratch copy as a Rust change
/// without a version bump would change it.
fn scratch_contract(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let mut c: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo().join(pp_runtime::contract::PYTHON_CONTRACT)).unwrap(),
    )
    .unwrap();
    edit(&mut c["frames"]["KeypointFrame"]);
    let path = dir.join("contract.json");
    std::fs::write(&path, serde_json::to_string_pretty(&c).unwrap()).unwrap();
    path
}

const LOAD_CONTRACT: &str = r#"
import sys
from pointpolicy.contract import Contract, ContractError
try:
    Contract(sys.argv[1])
except ContractError as e:
    print(e, file=sys.stderr)
    sys.exit(3)
print("accepted")
"#;

#[test]
fn python_refuses_a_contract_whose_layout_changed_without_a_version_bump() {
    let t = TestDeployment::new("pylayout");
    // The committed contract is accepted.
    let stock = scratch_contract(&t.dir, |_| {});
    let o = run_python(LOAD_CONTRACT, &[stock.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));

    // Two fields swapped in order (offsets and sizes kept, as a reordered struct of equal
    // field sizes would be): the offsets no longer follow from the order.
    let swapped = scratch_contract(&t.dir, |f| {
        let fields = f["fields"].as_array_mut().unwrap();
        let a = fields.iter().position(|x| x["name"] == "tracking").unwrap();
        let b = fields
            .iter()
            .position(|x| x["name"] == "gripper_closed")
            .unwrap();
        fields.swap(a, b);
    });
    let o = run_python(LOAD_CONTRACT, &[swapped.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("KeypointFrame.gripper_closed") && err.contains("offset"),
        "{err}"
    );

    // Two fields renamed into each other's places with their offsets (a consistent layout, but
    // not v4's): the fingerprint of v4 does not match.
    let renamed = scratch_contract(&t.dir, |f| {
        for x in f["fields"].as_array_mut().unwrap() {
            if x["name"] == "tracking" {
                x["name"] = "tracking_status".into();
            }
        }
    });
    let o = run_python(LOAD_CONTRACT, &[renamed.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("KeypointFrame v4") && err.contains("without a version bump"),
        "{err}"
    );
}

/// A Python process with another layout of KeypointFrame (v5, one field more, its version bumped
/// as it should be) against a deployment that runs v4: the Python side refuses the port with
/// the service and the type it asked for, and reads nothing.
#[test]
fn python_refuses_the_ports_of_a_deployment_with_another_layout() {
    let t = TestDeployment::new("pyother");
    let config = t.write_config("");
    let ipc = Ipc::open(&t.deployment(), "rust-side").unwrap();
    let _out = ipc.publisher::<KeypointFrame>().unwrap();
    let mut v5 = shared_types::layout::all_frame_layouts()
        .into_iter()
        .find(|l| l.frame == "KeypointFrame")
        .unwrap();
    v5.version = 5;
    v5.fields.push(shared_types::layout::FieldLayout {
        name: "confidence",
        offset: v5.size,
        size: 8,
        type_name: "f64",
    });
    v5.size += 8;
    let contract = scratch_contract(&t.dir, |f| {
        f["version"] = 5.into();
        f["type_name"] = "pointpolicy::KeypointFrame.v5".into();
        f["size"] = v5.size.into();
        f["fingerprint"] = format!("{:016x}", v5.fingerprint()).into();
        f["fields"]
            .as_array_mut()
            .unwrap()
            .push(serde_json::json!({"name": "confidence", "offset": v5.size - 8, "size": 8, "type": "f64"}));
    });
    let script = r#"
import sys
from pointpolicy import Contract, Deployment, Ipc, IpcError
c = Contract(sys.argv[2])
d = Deployment.read(sys.argv[1], contract=c)
try:
    Ipc(d, "python-v5").subscriber("keypoints")
except IpcError as e:
    print(e, file=sys.stderr)
    sys.exit(4)
print("opened")
"#;
    let o = run_python(
        script,
        &[config.to_str().unwrap(), contract.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("pointpolicy/{}/keypoints", t.name.as_str()))
            && err.contains("pointpolicy::KeypointFrame.v5"),
        "{err}"
    );
}

/// The simulator deployment with its policy written in Python (the scripted circle,
/// python/examples/circle_policy.py) behind `pp-policy`'s `python` backend.
#[test]
fn a_python_policy_drives_the_simulator_deployment() {
    let t = TestDeployment::new("pysim");
    let circle = repo().join("python/examples/circle_policy.py");
    let config = sim_deployment(&t, |table| {
        let policy = table["policy"].as_table_mut().unwrap();
        policy.insert("backend".into(), "python".into());
        let mut py = toml::Table::new();
        py.insert(
            "interpreter".into(),
            python().to_string_lossy().into_owned().into(),
        );
        py.insert(
            "policy".into(),
            format!("{}:CirclePolicy", circle.display()).into(),
        );
        let mut options = toml::Table::new();
        options.insert(
            "center_m".into(),
            toml::Value::Array(vec![0.45.into(), 0.0.into(), 0.30.into()]),
        );
        py.insert("options".into(), options.into());
        policy.insert("python".into(), py.into());
    });
    let summary = t.dir.join("sim.json");
    let commands = CommandWatch::start(&t);
    let (stdout, r) = run_deployment(&t, &config, 14);
    let commands = commands.stop();
    let policy = report_service(&r, "policy");
    assert_eq!(policy["restarts"], 0, "{policy}\n{stdout}");
    assert_eq!(policy["exit"], "exit 0", "{policy}\n{stdout}");
    let handled = policy["handled"].as_u64().unwrap();
    assert!(
        handled >= 30,
        "the Python policy acted on {handled} cycles\n{stdout}"
    );
    assert_eq!(policy["rejected"], 0, "{policy}\n{stdout}");
    // Every cycle got an action: the controller took as many as the policy published. It
    // refuses those that come while the arm is held (`REJECTED_NOT_RUNNING`: start-up until
    // the watchdog's first Run, and any Hold a loaded machine's late heartbeat brings) or
    // too late (`REJECTED_STALE`: the first cycle, while the tracker warms up), but no action
    // of the circle for what it asks.
    let controller = report_service(&r, "controller");
    assert!(commands.seen >= 30, "{commands:?}\n{stdout}");
    assert_eq!(commands.action_rejected, 0, "{commands:?}\n{stdout}");
    assert_eq!(
        controller["rejected"].as_u64().unwrap(),
        commands.late_or_held,
        "{controller} {commands:?}\n{stdout}"
    );
    let commanded = controller["handled"].as_u64().unwrap();
    assert!(
        commanded + 2 >= handled && commanded <= handled,
        "policy {handled} actions, controller {commanded}\n{stdout}"
    );
    let camera = report_service(&r, "camera");
    let last = camera["last_cycle"].as_u64().unwrap_or(0);
    assert!(
        policy["last_cycle"].as_u64().unwrap() + 2 >= last,
        "policy {policy}, camera {camera}"
    );
    // The report shows the Python policy's part of each cycle from its stamps.
    let lat = &r["latency"]["policy"];
    assert!(lat["samples"].as_u64().unwrap() >= 30, "{lat}\n{stdout}");
    assert!(lat["p99_ms"].as_f64().unwrap() < 50.0, "{lat}");
    // The circle, not the start-up, drove the arm: more than 2 s of its actions went through
    // (a loaded machine's Holds take time from the run, not this).
    let accepted = commands.seen - commands.late_or_held - commands.action_rejected;
    assert!(accepted >= 12, "{commands:?}\n{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert!(
        s["hand_travel_m"].as_f64().unwrap() > 0.1,
        "the circle moves the simulated hand: {s}"
    );
    assert_eq!(t.leftovers(), Vec::<PathBuf>::new());
}

/// The controller's commands as the test saw them, by why they were refused.
#[derive(Debug, Default)]
struct Commands {
    seen: u64,
    /// Refused for the pipeline's timing, whatever the policy: the arm was held (the
    /// watchdog's verdict was not Run), or the cycle was stale by the time its action came.
    late_or_held: u64,
    /// Refused for the action itself (not finite, out of order).
    action_rejected: u64,
}

/// Counts the controller's commands on a thread of its own while the deployment runs.
struct CommandWatch {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<Commands>,
}

impl CommandWatch {
    fn start(t: &TestDeployment) -> CommandWatch {
        use shared_types::TargetCommand;
        use shared_types::command_flags::{REJECTED, REJECTED_NOT_RUNNING, REJECTED_STALE};
        use std::sync::atomic::Ordering;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let deployment = t.deployment();
        let flag = stop.clone();
        let (ready, opened) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let ipc = Ipc::open(&deployment, "command-watch").unwrap();
            let sub = ipc.subscriber::<TargetCommand>().unwrap();
            ready.send(()).unwrap();
            let mut c = Commands::default();
            let mut count = |cmd: &TargetCommand| {
                c.seen += 1;
                if cmd.flags & (REJECTED_NOT_RUNNING | REJECTED_STALE) != 0 {
                    c.late_or_held += 1;
                } else if cmd.flags & REJECTED != 0 {
                    c.action_rejected += 1;
                }
            };
            while !flag.load(Ordering::Relaxed) {
                sub.drain(&mut count).unwrap();
                std::thread::sleep(Duration::from_millis(20));
            }
            sub.drain(&mut count).unwrap();
            c
        });
        // Subscribed before the controller starts: it sees every command.
        opened.recv_timeout(Duration::from_secs(10)).unwrap();
        CommandWatch { stop, thread }
    }

    fn stop(self) -> Commands {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

/// The example policy that runs a trained model through PyTorch (python/examples/
/// torch_policy.py) acts as the Rust `onnx` backend does on the same observations: the first
/// 25 frames of a demonstration of the shipped bread model's dataset, through both.
#[test]
fn the_torch_example_policy_acts_as_the_onnx_backend() {
    use pp_policy::onnx::{OnnxPolicy, OnnxPolicyConfig};
    let script = r#"
import json, sys
import numpy as np
sys.path.insert(0, "python/examples")
from torch_policy import TorchPolicy
from pointpolicy import CONTRACT, Observation
d = np.load("datasets/bread_on_plate.npz")
p = TorchPolicy(model="models/bread_on_plate/bread_on_plate.onnx", object_points=10)
out = []
for i in range(25):
    robot = d["robot_points"][i].astype(np.float64)
    objects = d["object_points"][i].astype(np.float64)
    closed = bool(d["gripper"][i] > 0)
    a = p.act(Observation(cycle_id=i, episode=1, robot_points=robot, object_points=objects,
                          object_visible=np.ones(10, bool), tracking="Ok", gripper_closed=closed,
                          frame=CONTRACT.frames["KeypointFrame"]()))
    out.append(dict(robot=robot.tolist(), objects=objects.tolist(), closed=closed,
                    position=np.asarray(a.position_m).tolist(),
                    orientation=np.asarray(a.orientation_xyzw).tolist(), close=a.gripper_close))
print(json.dumps(out))
"#;
    let o = Command::new(python())
        .arg("-c")
        .arg(script)
        .current_dir(repo())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let steps: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();
    let mut rust = OnnxPolicy::load(&OnnxPolicyConfig {
        model: repo().join("models/bread_on_plate/bread_on_plate.onnx"),
        object_points: 10,
        task: Some("bread_on_plate".into()),
        threads: 1,
        execution_provider: Default::default(),
        reset_position_m: [0.45, 0.0, 0.30],
    })
    .unwrap();
    let mut worst = 0.0f64;
    for (i, s) in steps.iter().enumerate() {
        let mut obs = keypoint_frame(i as u64);
        obs.robot_points_m = serde_json::from_value(s["robot"].clone()).unwrap();
        let objects: Vec<[f64; 3]> = serde_json::from_value(s["objects"].clone()).unwrap();
        obs.object_points_m[..10].copy_from_slice(&objects);
        obs.object_count = 10;
        obs.object_visible_mask = 0x3ff;
        obs.tracking = TrackingStatus::Ok as u32;
        obs.gripper_closed = u32::from(s["closed"].as_bool().unwrap());
        // SAFETY: ActionFrame is plain old data; all zeros is a valid value.
        let mut a: ActionFrame = unsafe { core::mem::zeroed() };
        pp_policy::act_on(&mut rust, &obs, &mut a).unwrap();
        let p: [f64; 3] = serde_json::from_value(s["position"].clone()).unwrap();
        let q: [f64; 4] = serde_json::from_value(s["orientation"].clone()).unwrap();
        let dp = (0..3)
            .map(|k| (p[k] - a.target_pose.position_m[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        let dot: f64 = (0..4)
            .map(|k| q[k] * a.target_pose.orientation_xyzw[k])
            .sum();
        worst = worst.max(dp);
        assert!(
            dp < 1e-4,
            "step {i}: {p:?} against {:?}",
            a.target_pose.position_m
        );
        assert!(
            dot.abs() > 1.0 - 1e-6,
            "step {i}: {q:?} against {:?}",
            a.target_pose.orientation_xyzw
        );
        assert_eq!(
            s["close"].as_bool().unwrap(),
            a.gripper_close == 1,
            "step {i}: gripper"
        );
    }
    eprintln!("torch example against the onnx backend: worst position difference {worst:.2e} m");
}

/// Mistakes in `[policy.python]` stop the policy with exit status 2 and an error line naming
/// the file and the key, whether `pp-policy` finds them or the Python host does.
#[test]
fn python_backend_mistakes_name_the_file_and_the_key() {
    let t = TestDeployment::new("pybad");
    let circle = repo().join("python/examples/circle_policy.py");
    let py = python();
    let cases = [
        (
            "[policy]\nbackend = \"python\"\n".to_owned(),
            "policy.python.policy",
            "expected the policy class",
        ),
        (
            format!(
                "[policy]\nbackend = \"python\"\n[policy.python]\ninterpreter = \"/nonexistent/python3\"\npolicy = \"{}:CirclePolicy\"\n",
                circle.display()
            ),
            "policy.python.interpreter",
            "cannot run /nonexistent/python3",
        ),
        (
            format!(
                "[policy]\nbackend = \"python\"\n[policy.python]\ninterpreter = \"{}\"\npolicy = \"/nonexistent/p.py:P\"\n",
                py.display()
            ),
            "policy.python.policy",
            "no file /nonexistent/p.py",
        ),
        (
            format!(
                "[policy]\nbackend = \"python\"\n[policy.python]\ninterpreter = \"{}\"\npolicy = \"{}:SquarePolicy\"\n",
                py.display(),
                circle.display()
            ),
            "policy.python.policy",
            "has no SquarePolicy",
        ),
        (
            format!(
                "[policy]\nbackend = \"python\"\n[policy.python]\ninterpreter = \"{}\"\npolicy = \"{}:CirclePolicy\"\noptions = {{ radius = 0.1 }}\n",
                py.display(),
                circle.display()
            ),
            "policy.python.options",
            "unexpected keyword argument 'radius'",
        ),
    ];
    for (body, key, what) in cases {
        let config = t.write_config(&body);
        let o = Command::new(common::bin("pp-policy"))
            .arg("--config")
            .arg(&config)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{key}: {}", text(&o));
        let stderr = String::from_utf8_lossy(&o.stderr);
        let errors: Vec<&str> = stderr
            .lines()
            .filter(|l| l.starts_with("error: "))
            .collect();
        assert_eq!(errors.len(), 1, "{stderr}");
        let line = errors[0];
        assert!(line.contains(&config.display().to_string()), "{line}");
        assert!(line.contains(&format!("key `{key}`")), "{line}");
        assert!(line.contains(what), "{what}: {line}");
    }
}

/// A Python process of the services' user, through the Python API: Run verdicts and targets
/// into the real bridge (loopback arm), unsigned, signed with a guessed key, and a genuine
/// target replayed; then heartbeats of a bridge that does not run, into the real watchdog.
/// The arm does not move, the watchdog does not see the bridge, and the bridge counts every
/// frame it refused.
const ROGUE: &str = r#"
import hmac, hashlib, os, sys, time, ctypes
from pointpolicy import Deployment, Ipc
d = Deployment.read(sys.argv[1])
ipc = Ipc(d, "rogue")
phase = sys.argv[2]
epoch = time.monotonic_ns()
guessed = os.urandom(32)
def sign(frame, key):
    n = type(frame).mac.offset
    raw = ctypes.string_at(ctypes.addressof(frame), n)
    frame.mac[:] = hmac.new(key, raw, hashlib.sha256).digest()[:16]
if phase == "bridge":
    verdicts, targets = ipc.publisher("verdict"), ipc.publisher("target")
    V, T = verdicts.frame, targets.frame
    for i in range(1, 61):
        now = time.monotonic_ns()
        v = V(seq=i, epoch=epoch, t_ns=now, cycle_id=i, state=0, reason=0, source=0)
        t = T(seq=i, epoch=epoch, cycle_id=i, gripper_close=0, flags=0)
        t.stamps.t_capture_ns[:] = [now - 20_000_000] * 2
        t.stamps.t_command_ns = now
        t.pose.position_m[:] = [0.53, 0.0, 0.35]
        t.pose.orientation_xyzw[:] = [1.0, 0.0, 0.0, 0.0]
        if i % 2 == 0:
            sign(v, guessed)
            sign(t, guessed)
        verdicts.publish(v)
        targets.publish(t)
        time.sleep(0.02)
    # A genuine target (the controller's key, read as a process that has it would), sent,
    # then sent again: the copy is a replay.
    t = T(seq=1000, epoch=epoch + 1, cycle_id=1000, gripper_close=0, flags=0)
    t.stamps.t_capture_ns[:] = [time.monotonic_ns() - 20_000_000] * 2
    t.stamps.t_command_ns = time.monotonic_ns()
    t.pose.position_m[:] = [0.53, 0.0, 0.35]
    t.pose.orientation_xyzw[:] = [1.0, 0.0, 0.0, 0.0]
    sign(t, d.key("controller"))
    for _ in range(2):
        targets.publish(t)
        time.sleep(0.05)
else:
    beats = ipc.publisher("heartbeat")
    H = beats.frame
    for i in range(1, 41):
        h = H(seq=i, epoch=epoch, t_ns=time.monotonic_ns(), last_cycle_id=2**64 - 1,
              service=5, state=1, fault=0, pid=os.getpid())
        if i % 2 == 0:
            sign(h, guessed)
        beats.publish(h)
        time.sleep(0.02)
print("sent")
"#;

#[test]
fn a_python_process_that_writes_verdicts_targets_and_heartbeats_does_not_move_the_arm() {
    use common::{Service, heartbeat, wait_for_any};
    use shared_types::{Heartbeat, RobotMode, RobotState, SafetyVerdict, ServiceId, VerdictReason};
    assert_eq!(ServiceId::FrankaBridge as u32, 5, "the script's bridge id");
    let t = TestDeployment::new("pyrogue");
    let config = t.write_config(
        "[franka-bridge]\nbackend = \"loopback\"\n[watchdog]\nservices = [\"franka-bridge\"]\n",
    );
    {
        let ipc = Ipc::open(&t.deployment(), "observer").unwrap();
        let states = ipc.subscriber::<RobotState>().unwrap();
        let beats = ipc.subscriber::<Heartbeat>().unwrap();
        let verdicts = ipc.subscriber::<SafetyVerdict>().unwrap();

        let mut bridge = Service::start("franka-bridge", &config);
        wait_for_any(&states, Duration::from_secs(10), |_| true).expect("the bridge is up");
        let before = heartbeat(&beats, ServiceId::FrankaBridge).counters.rejected;
        let o = run_python(ROGUE, &[config.to_str().unwrap(), "bridge"]);
        assert!(o.status.success(), "{}", text(&o));
        std::thread::sleep(Duration::from_millis(200));
        let mut newest = None;
        states.drain(|s| newest = Some(*s)).unwrap();
        let s = newest.expect("robot states");
        assert_eq!(s.has_target, 0, "a rogue target moved the arm: {s:?}");
        assert_eq!(s.mode, RobotMode::Holding as u32, "{s:?}");
        assert!((s.ee_pose.position_m[0] - 0.5).abs() < 1e-6, "{s:?}");
        let after = heartbeat(&beats, ServiceId::FrankaBridge).counters.rejected;
        // 60 verdicts and 60 targets without a valid MAC, the genuine target without a Run,
        // and its replay.
        assert!(
            after >= before + 120,
            "refused but not counted: {before} -> {after}"
        );
        bridge.stop();

        let mut watchdog = Service::start("watchdog", &config);
        wait_for_any(&verdicts, Duration::from_secs(10), |_| true).expect("the watchdog is up");
        let o = run_python(ROGUE, &[config.to_str().unwrap(), "heartbeat"]);
        assert!(o.status.success(), "{}", text(&o));
        let v = wait_for_any(&verdicts, Duration::from_secs(1), |_| true).unwrap();
        assert!(
            v.reason == VerdictReason::Startup as u32 && v.source == ServiceId::FrankaBridge as u32,
            "forged heartbeats made the bridge look alive: {v:?}"
        );
        watchdog.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}
