//! Helpers shared by the multi-process tests.

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ExitStatus};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

/// A binary of the workspace, built beside this test (`cargo nextest run --workspace`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not built: run the tests of the whole workspace",
        path.display()
    );
    path
}

/// The lines a child writes to stdout, read on a thread, with a deadline per wait.
pub struct Lines {
    rx: Receiver<String>,
    pub seen: Vec<String>,
    /// Lines before this index were consumed by an earlier `wait_for`.
    cursor: usize,
}

impl Lines {
    pub fn of(child: &mut Child) -> Lines {
        let out = child.stdout.take().expect("stdout piped");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Lines {
            rx,
            seen: Vec::new(),
            cursor: 0,
        }
    }

    /// Waits until a line not yet consumed satisfies `pred` (or `timeout` passes); returns it
    /// and consumes it and the lines before it.
    pub fn wait_for(&mut self, timeout: Duration, pred: impl Fn(&str) -> bool) -> Option<String> {
        let end = Instant::now() + timeout;
        if let Some(i) = self.seen[self.cursor..].iter().position(|l| pred(l)) {
            self.cursor += i + 1;
            return Some(self.seen[self.cursor - 1].clone());
        }
        self.cursor = self.seen.len();
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok(l) => {
                    self.seen.push(l.clone());
                    self.cursor = self.seen.len();
                    if pred(&l) {
                        return Some(l);
                    }
                }
                Err(_) => return None,
            }
        }
        None
    }

    /// Everything until the writer closes its end (or `timeout`).
    pub fn drain(&mut self, timeout: Duration) {
        let end = Instant::now() + timeout;
        while let Some(left) = end.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok(l) => self.seen.push(l),
                Err(_) => return,
            }
        }
    }
}

pub fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child, not yet reaped.
    unsafe { libc::kill(child.id() as i32, sig) };
}

/// Waits for `child` to exit, at most `timeout`; kills it and panics past that.
pub fn wait_with_deadline(child: &mut Child, timeout: Duration) -> ExitStatus {
    let end = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("process {} did not exit within {timeout:?}", child.id());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The state letter of a process in /proc (R, S, Z, ...), or None if it does not exist.
pub fn proc_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Format: pid (comm) S ...; comm may contain spaces, so split after the last ')'.
    stat.rsplit_once(')')
        .and_then(|(_, rest)| rest.trim_start().chars().next())
}

/// Writes the simulator's reference of `task` (`bread-on-plate`, ...) at `seed` into `out`: the
/// cameras' calibration and the annotated first stereo pair, what a user makes once per cell
/// (`pp-sim demos --count 0`; scripts/run.sh does it before the main job).
pub fn write_sim_reference(task: &str, seed: u64, out: &std::path::Path) {
    let made = std::process::Command::new(bin("pp-sim"))
        .args(["demos", "--task", task, "--count", "0", "--seed"])
        .arg(seed.to_string())
        .arg("--out")
        .arg(out)
        .output()
        .expect("run pp-sim demos");
    assert!(
        made.status.success(),
        "pp-sim demos: {}",
        String::from_utf8_lossy(&made.stderr)
    );
}

/// Starts `pp-<service>` on `config`, its output discarded (shown with `PP_TEST_LOGS=1`, for
/// reading why a test failed).
pub fn start_quiet(service: &str, config: &std::path::Path) -> Child {
    let shown = std::env::var_os("PP_TEST_LOGS").is_some();
    let out = || {
        if shown {
            std::process::Stdio::inherit()
        } else {
            std::process::Stdio::null()
        }
    };
    std::process::Command::new(bin(&format!("pp-{service}")))
        .arg("--config")
        .arg(config)
        .stdout(out())
        .stderr(out())
        .spawn()
        .unwrap_or_else(|e| panic!("start pp-{service}: {e}"))
}

/// Sequence numbers of the stereo frames `sub` receives within `timeout`, at most `want`.
pub fn receive_stereo(
    sub: &pp_runtime::ipc::FrameSubscriber<shared_types::StereoFrame>,
    want: usize,
    timeout: Duration,
) -> Vec<u64> {
    let end = Instant::now() + timeout;
    let mut seqs = Vec::new();
    while seqs.len() < want && Instant::now() < end {
        sub.drain(|f| seqs.push(f.header.frame_seq))
            .expect("receive");
        std::thread::sleep(Duration::from_millis(5));
    }
    seqs
}

/// The simulator's deployment (deploy/config/sim.toml) as a test deployment of its own: the
/// trained policy's model from the repository, the reference written into the test's folder,
/// the simulator's summary, calibration and the recorder's files there too. `edit` changes the
/// file's sections before it is written. Returns the config's path.
pub fn sim_deployment(
    t: &pp_runtime::testing::TestDeployment,
    edit: impl FnOnce(&mut toml::Table),
) -> PathBuf {
    let mut table: toml::Table = include_str!("../../../deploy/config/sim.toml")
        .parse()
        .unwrap();
    // The test deployment's name and folders; the file's timing (its cycle deadline) stays.
    let mut deployment = table.remove("deployment").unwrap();
    let deployment = deployment.as_table_mut().unwrap();
    deployment.remove("name");
    deployment.remove("state_dir");
    let onnx = table["policy"]["onnx"].as_table_mut().unwrap();
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(onnx["model"].as_str().unwrap());
    onnx.insert("model".into(), model.to_string_lossy().into_owned().into());
    let path =
        |name: &str| -> toml::Value { t.dir.join(name).to_string_lossy().into_owned().into() };
    let sim = table["sim"].as_table_mut().unwrap();
    sim.insert("summary_path".into(), path("sim.json"));
    sim.insert("calibration_path".into(), path("calibration.json"));
    // The annotated reference the main job makes before it runs (scripts/run.sh).
    let seed = table["sim"]["seed"].as_integer().unwrap() as u64;
    write_sim_reference("bread-on-plate", seed, &t.dir.join("reference"));
    let tracker = table["tracker"].as_table_mut().unwrap();
    tracker.insert("calibration".into(), path("reference/calibration.json"));
    tracker.insert(
        "annotation".into(),
        path("reference/bread_on_plate/reference/annotation.json"),
    );
    if let Some(recorder) = table.get_mut("recorder").and_then(|r| r.as_table_mut()) {
        recorder.insert("folder".into(), path("recordings"));
        recorder.insert("calibration".into(), path("reference/calibration.json"));
    }
    edit(&mut table);
    t.write_config_with(
        &toml::to_string(&deployment).unwrap(),
        &toml::to_string(&table).unwrap(),
    )
}

/// Runs `pointpolicy run` on `config` for `seconds`; returns its stdout and its JSON report,
/// after asserting that it exited 0.
pub fn run_deployment(
    t: &pp_runtime::testing::TestDeployment,
    config: &std::path::Path,
    seconds: u32,
) -> (String, serde_json::Value) {
    let report = t.dir.join("report.json");
    let out = std::process::Command::new(bin("pointpolicy"))
        .args(["run", "--duration", &seconds.to_string(), "--config"])
        .arg(config)
        .arg("--report-json")
        .arg(&report)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    (stdout, r)
}

/// A service's row in the launcher's JSON report (`pointpolicy run --report-json`).
pub fn report_service<'a>(report: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    report["services"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == name)
        .unwrap_or_else(|| panic!("{name} not in the report: {report}"))
}

/// A service process, stopped (SIGTERM, exit 0) or killed by the test, and killed if the test
/// fails before it does either.
pub struct Service(pub Child);

impl Service {
    pub fn start(service: &str, config: &std::path::Path) -> Service {
        Service(start_quiet(service, config))
    }

    /// SIGTERM; it must exit 0 within 5 s.
    pub fn stop(&mut self) {
        signal(&self.0, libc::SIGTERM);
        let status = wait_with_deadline(&mut self.0, Duration::from_secs(5));
        assert_eq!(status.code(), Some(0), "{status}");
    }

    /// SIGKILL, and reaped.
    pub fn kill(&mut self) {
        signal(&self.0, libc::SIGKILL);
        wait_with_deadline(&mut self.0, Duration::from_secs(5));
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// The newest of the frames `sub` receives that satisfies `pred`, waiting at most `timeout`
/// for one.
pub fn wait_for_any<T: Copy + shared_types::Frame>(
    sub: &pp_runtime::ipc::FrameSubscriber<T>,
    timeout: Duration,
    pred: impl Fn(&T) -> bool,
) -> Option<T> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        let mut hit = None;
        sub.drain(|f| {
            if pred(f) {
                hit = Some(*f);
            }
        })
        .expect("receive");
        if hit.is_some() {
            return hit;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    None
}

/// The newest frame `sub` receives once it satisfies `pred`, waiting at most `timeout`.
pub fn wait_for_newest<T: Copy + shared_types::Frame>(
    sub: &pp_runtime::ipc::FrameSubscriber<T>,
    timeout: Duration,
    pred: impl Fn(&T) -> bool,
) -> Option<T> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        let mut newest = None;
        sub.drain(|f| newest = Some(*f)).expect("receive");
        if let Some(f) = newest
            && pred(&f)
        {
            return Some(f);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// The newest heartbeat of `service`, waiting at most 5 s for one.
pub fn heartbeat(
    sub: &pp_runtime::ipc::FrameSubscriber<shared_types::Heartbeat>,
    service: shared_types::ServiceId,
) -> shared_types::Heartbeat {
    let mut newest = None;
    let end = Instant::now() + Duration::from_secs(5);
    while Instant::now() < end {
        sub.drain(|h| {
            if h.service == service as u32 {
                newest = Some(*h);
            }
        })
        .unwrap();
        if let Some(h) = newest {
            // What was already on its way.
            std::thread::sleep(Duration::from_millis(40));
            sub.drain(|h| {
                if h.service == service as u32 {
                    newest = Some(*h);
                }
            })
            .unwrap();
            return newest.unwrap_or(h);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("no heartbeat of {service:?}");
}

/// The skeleton deployment (deploy/config/skeleton.toml) as `t`'s, with `deployment_keys`
/// added to its `[deployment]`; the file's path.
pub fn skeleton_config(
    t: &pp_runtime::testing::TestDeployment,
    deployment_keys: &str,
) -> std::path::PathBuf {
    let skeleton = include_str!("../../../deploy/config/skeleton.toml");
    let mut table: toml::Table = skeleton.parse().expect("skeleton.toml parses");
    table.remove("deployment");
    t.write_config_with(deployment_keys, &toml::to_string(&table).unwrap())
}
