//! `gateway-bench`: one hop between two hosts over the gateways (iceoryx2 on host A, Zenoh over
//! TLS on a veth pair, iceoryx2 on host B) against the same hop over iceoryx2 on one host, for a
//! `KeypointFrame`, a `RobotState` and a `StereoFrame` (for when pixels must cross), in one run;
//! and each gateway's estimate of the other's clock against the truth: zero between two network
//! namespaces, and 1000 s with host A under a time namespace of its own.
//!
//! Latency is the receiver's `CLOCK_MONOTONIC` at receipt minus the sender's stamp in the frame,
//! which the gateway moved onto the receiver's clock (so with the injected offset, a wrong
//! translation shows as 1000 s). Root, iproute2 and openssl are needed (`pp_system_tests::netns`).
//!
//! ```text
//! cargo build --release --workspace --bins
//! sudo target/release/gateway-bench [--frames 1000] [--json target/bench/gateway.json]
//! ```

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand, ValueEnum};
use hdrhistogram::Histogram;
use pp_runtime::config::ConfigFile;
use pp_runtime::ipc::Ipc;
use pp_runtime::monotonic_ns;
use pp_system_tests::netns::{Certificates, TwoHosts, unavailable};
use serde_json::json;
use shared_types::{KeypointFrame, RobotState, StereoFrame};

#[derive(Parser)]
#[command(name = "gateway-bench")]
struct Cli {
    #[command(subcommand)]
    role: Option<Role>,
    /// Frames per case (a tenth of it for the StereoFrame).
    #[arg(long, default_value_t = 1000)]
    frames: u64,
    /// Where to write the results.
    #[arg(long, default_value = "target/bench/gateway.json")]
    json: PathBuf,
}

#[derive(Subcommand)]
enum Role {
    /// (internal) one host's end: its gateway as a child, and the sender or the receiver.
    Node {
        #[arg(long)]
        config: PathBuf,
        /// The host, or none: both ends in this process on one host's iceoryx2.
        #[arg(long)]
        host: Option<String>,
        #[arg(long)]
        frame: Case,
        #[arg(long)]
        send: bool,
        #[arg(long)]
        frames: u64,
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Case {
    Keypoints,
    RobotState,
    Stereo,
}

impl Case {
    const ALL: [Case; 3] = [Case::Keypoints, Case::RobotState, Case::Stereo];

    fn name(self) -> &'static str {
        match self {
            Case::Keypoints => "KeypointFrame",
            Case::RobotState => "RobotState",
            Case::Stereo => "StereoFrame",
        }
    }

    /// Who publishes it on host A and who reads it on host B: the cell the gateways derive
    /// the crossing from.
    fn services(self) -> (&'static str, &'static str) {
        match self {
            Case::Keypoints => ("tracker", "policy"),
            Case::RobotState => ("franka-bridge", "controller"),
            Case::Stereo => ("camera", "tracker"),
        }
    }

    /// Frames per second sent.
    fn rate_hz(self) -> f64 {
        match self {
            Case::Stereo => 30.0,
            _ => 200.0,
        }
    }
}

const PORT: u16 = 7447;
const OFFSET_S: u64 = 1000;

fn main() {
    let cli = Cli::parse();
    match cli.role {
        Some(Role::Node {
            config,
            host,
            frame,
            send,
            frames,
            out,
        }) => node(
            &config,
            host.as_deref(),
            frame,
            send,
            frames,
            out.as_deref(),
        ),
        None => {
            if let Some(why) = unavailable() {
                eprintln!("gateway-bench: two hosts cannot be made here: {why}");
                std::process::exit(2);
            }
            run(cli.frames, &cli.json)
        }
    }
}

/// The cell's file for `case`: host A runs its publisher, host B its reader, each with its own
/// iceoryx2 root, `/dev/shm` and state folder; TLS with the cell's certificates.
fn cell_config(dir: &Path, hosts: &TwoHosts, certs: &Certificates, case: Case) -> PathBuf {
    let (a, b) = case.services();
    let folder = |name: &str| {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).unwrap();
        d.display().to_string()
    };
    let mut text = format!(
        "[deployment]\nname = \"gwbench\"\nkey_dir = \"{}\"\n\n[gateway]\nca_certificate = \"{}\"\nsummary_path = \"{}\"\n",
        dir.join("keys").display(),
        certs.ca().display(),
        dir.join("gateway-{host}.json").display()
    );
    for (i, (host, service)) in [("a", a), ("b", b)].into_iter().enumerate() {
        text.push_str(&format!(
            "\n[hosts.{host}]\nservices = [\"{service}\"]\naddress = \"{}:{PORT}\"\niceoryx2_root = \"{}\"\nshm_dir = \"{}\"\nstate_dir = \"{}\"\ncertificate = \"{}\"\nprivate_key = \"{}\"\n",
            hosts.addr[i],
            folder(&format!("{host}-iox")),
            folder(&format!("{host}-shm")),
            dir.join(format!("{host}-state")).display(),
            certs.certificate(host).display(),
            certs.private_key(host).display(),
        ));
    }
    let path = dir.join(format!("{}.toml", case.name()));
    std::fs::write(&path, text).unwrap();
    path
}

fn me() -> PathBuf {
    std::env::current_exe().expect("this program")
}

fn node_command(
    config: &Path,
    host: Option<&str>,
    case: Case,
    send: bool,
    frames: u64,
) -> Vec<String> {
    let mut args = vec![
        "node".to_owned(),
        "--config".into(),
        config.display().to_string(),
        "--frame".into(),
        case.to_possible_value().unwrap().get_name().to_owned(),
        "--frames".into(),
        frames.to_string(),
    ];
    if let Some(h) = host {
        args.extend(["--host".into(), h.into()]);
    }
    if send {
        args.push("--send".into());
    }
    args
}

fn run(frames: u64, json_path: &Path) {
    let dir = std::env::temp_dir().join(format!("gateway-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    pp_runtime::auth::make_keys(&dir.join("keys"), &pp_runtime::auth::SIGNERS).unwrap();
    let mut rows = Vec::new();
    let mut clocks = Vec::new();
    for offset in [None, Some(OFFSET_S)] {
        let hosts = TwoHosts::new("gwb");
        let certs = Certificates::make(
            &dir.join("certs"),
            "bench-ca",
            &[("a", &hosts.addr[0]), ("b", &hosts.addr[1])],
        );
        for case in Case::ALL {
            let n = if case == Case::Stereo {
                frames / 10
            } else {
                frames
            };
            let config = cell_config(&dir, &hosts, &certs, case);
            let out = dir.join(format!("{}-{}.json", case.name(), offset.unwrap_or(0)));
            let mut receiver = hosts.command(1, None, &me());
            receiver
                .args(node_command(&config, Some("b"), case, false, n))
                .arg("--out")
                .arg(&out);
            let mut receiver = spawn(receiver);
            let mut sender = hosts.command(0, offset, &me());
            sender.args(node_command(&config, Some("a"), case, true, n));
            let mut sender = spawn(sender);
            wait(&mut sender, Duration::from_secs(120));
            wait(&mut receiver, Duration::from_secs(30));
            let r: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
            rows.push(json!({"frame": case.name(), "path": "gateway", "clock_offset_s": offset.unwrap_or(0), "latency": r}));
            for host in ["a", "b"] {
                let g: serde_json::Value = serde_json::from_str(
                    &std::fs::read_to_string(dir.join(format!("gateway-{host}.json"))).unwrap(),
                )
                .unwrap();
                let peer = &g["peers"][0];
                // Host B's view of A's clock is +offset; A's of B's is -offset.
                let truth_ns =
                    offset.unwrap_or(0) as i64 * 1_000_000_000 * if host == "b" { 1 } else { -1 };
                let est = peer["clock_offset_ns"].as_i64().unwrap_or(i64::MIN);
                clocks.push(json!({
                    "frame": case.name(), "host": host, "true_offset_ns": truth_ns,
                    "estimate_ns": est, "error_ns": est.saturating_sub(truth_ns),
                    "uncertainty_ns": peer["clock_uncertainty_ns"], "samples": peer["clock_samples"],
                }));
            }
        }
    }
    // The same hop on one host's iceoryx2: both ends in one process, no gateway.
    for case in Case::ALL {
        let n = if case == Case::Stereo {
            frames / 10
        } else {
            frames
        };
        let config = dir.join("local.toml");
        std::fs::write(
            &config,
            format!(
                "[deployment]\nname = \"gwbenchlocal\"\niceoryx2_root = \"{}\"\n",
                {
                    let d = dir.join("local-iox");
                    std::fs::create_dir_all(&d).unwrap();
                    d.display().to_string()
                }
            ),
        )
        .unwrap();
        let out = dir.join(format!("{}-local.json", case.name()));
        let mut c = Command::new(me());
        c.args(node_command(&config, None, case, false, n))
            .arg("--out")
            .arg(&out);
        let mut c = spawn(c);
        wait(&mut c, Duration::from_secs(120));
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        rows.push(json!({"frame": case.name(), "path": "iceoryx2, one host", "clock_offset_s": 0, "latency": r}));
    }
    println!(
        "one hop (ms)                     path                 clock      frames     p50      p99      max"
    );
    for r in &rows {
        let l = &r["latency"];
        println!(
            "{:<32} {:<20} {:>+5} s {:>9} {:>8.3} {:>8.3} {:>8.3}",
            r["frame"].as_str().unwrap(),
            r["path"].as_str().unwrap(),
            r["clock_offset_s"].as_u64().unwrap(),
            l["received"],
            l["p50_ms"].as_f64().unwrap_or(f64::NAN),
            l["p99_ms"].as_f64().unwrap_or(f64::NAN),
            l["max_ms"].as_f64().unwrap_or(f64::NAN),
        );
    }
    println!(
        "clock offset                     host   true (s)    error (us)   uncertainty (us)  samples"
    );
    for c in &clocks {
        println!(
            "{:<32} {:<6} {:>+9.0} {:>12.1} {:>18.1} {:>8}",
            c["frame"].as_str().unwrap(),
            c["host"].as_str().unwrap(),
            c["true_offset_ns"].as_i64().unwrap() as f64 / 1e9,
            c["error_ns"].as_i64().unwrap() as f64 / 1e3,
            c["uncertainty_ns"].as_u64().unwrap_or(0) as f64 / 1e3,
            c["samples"],
        );
    }
    if let Some(parent) = json_path.parent() {
        let _ = std::fs::create_dir_all(parent);
    }
    std::fs::write(
        json_path,
        serde_json::to_string_pretty(&json!({"hops": rows, "clocks": clocks})).unwrap(),
    )
    .unwrap();
    println!("written: {}", json_path.display());
    let _ = std::fs::remove_dir_all(&dir);
}

fn spawn(mut c: Command) -> Child {
    c.stdin(Stdio::null()).spawn().expect("start a node")
}

fn wait(c: &mut Child, timeout: Duration) {
    let end = Instant::now() + timeout;
    loop {
        if let Some(s) = c.try_wait().unwrap() {
            assert!(s.success(), "a node failed: {s}");
            return;
        }
        if Instant::now() > end {
            let _ = c.kill();
            panic!("a node did not end within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The stamp the sender writes and the receiver reads, per frame type.
trait Stamp: shared_types::PlainData {
    fn set(&mut self, seq: u64, t_ns: u64);
    fn get(&self) -> (u64, u64);
}

impl Stamp for KeypointFrame {
    fn set(&mut self, seq: u64, t_ns: u64) {
        self.frame_seq = seq;
        self.stamps.t_tracked_ns = t_ns;
    }
    fn get(&self) -> (u64, u64) {
        (self.frame_seq, self.stamps.t_tracked_ns)
    }
}

impl Stamp for RobotState {
    fn set(&mut self, seq: u64, t_ns: u64) {
        self.seq = seq;
        self.t_ns = t_ns;
    }
    fn get(&self) -> (u64, u64) {
        (self.seq, self.t_ns)
    }
}

impl Stamp for StereoFrame {
    fn set(&mut self, seq: u64, t_ns: u64) {
        self.header.frame_seq = seq;
        self.header.stamps.t_camera_publish_ns = t_ns;
    }
    fn get(&self) -> (u64, u64) {
        (
            self.header.frame_seq,
            self.header.stamps.t_camera_publish_ns,
        )
    }
}

/// One host's end. With a host: enters its `/dev/shm`, starts its gateway, then sends or
/// receives; without: sends and receives on one iceoryx2 root.
fn node(
    config: &Path,
    host: Option<&str>,
    case: Case,
    send: bool,
    frames: u64,
    out: Option<&Path>,
) {
    if let Some(h) = host {
        // SAFETY: before any thread starts.
        unsafe { std::env::set_var(pp_runtime::hosts::HOST_ENV, h) };
    }
    let d = ConfigFile::read(config)
        .and_then(|f| f.deployment())
        .expect("the cell's file");
    pp_runtime::shm_root::enter(&d).expect("the host's /dev/shm");
    let mut gateway = host.map(|_| {
        Command::new(me().with_file_name("pp-gateway"))
            .arg("--config")
            .arg(config)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start pp-gateway (cargo build --release --workspace --bins)")
    });
    let result = match case {
        Case::Keypoints => hop::<KeypointFrame>(&d, host.is_some(), send, case, frames),
        Case::RobotState => hop::<RobotState>(&d, host.is_some(), send, case, frames),
        Case::Stereo => hop::<StereoFrame>(&d, host.is_some(), send, case, frames),
    };
    if let Some(g) = &mut gateway {
        // SAFETY: kill has no memory preconditions.
        unsafe { libc::kill(g.id() as i32, libc::SIGTERM) };
        let _ = g.wait();
    }
    if let (Some(out), Some(r)) = (out, result) {
        std::fs::write(out, serde_json::to_string(&r).unwrap()).unwrap();
    }
}

fn topic_of(case: Case) -> shared_types::names::Topic {
    use shared_types::names::Topic;
    match case {
        Case::Keypoints => Topic::Keypoints,
        Case::RobotState => Topic::RobotState,
        Case::Stereo => Topic::Stereo,
    }
}

fn hop<T: Stamp>(
    d: &pp_runtime::config::Deployment,
    remote: bool,
    send: bool,
    case: Case,
    frames: u64,
) -> Option<serde_json::Value> {
    let topic = topic_of(case);
    let period = Duration::from_secs_f64(1.0 / case.rate_hz());
    let sender = |ipc: &Ipc| {
        let out = ipc.publisher_as::<T>(topic).expect("publisher");
        let mut next = Instant::now();
        for seq in 1..=frames {
            out.publish_in_place(|f| {
                f.set(seq, monotonic_ns());
                true
            })
            .expect("publish");
            next += period;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
    };
    if remote && send {
        let ipc = Ipc::open(d, "bench-sender").expect("node");
        // The link up and the clocks exchanged (the gateway forwards nothing of a peer whose
        // clock it does not know).
        std::thread::sleep(Duration::from_secs(3));
        sender(&ipc);
        // The last frames on their way before the gateway goes.
        std::thread::sleep(Duration::from_secs(1));
        return None;
    }
    let receiving = {
        let d = d.clone();
        std::thread::spawn(move || {
            receive::<T>(&d, topic, frames, frames as f64 / case.rate_hz() + 15.0)
        })
    };
    if !remote {
        let ipc = Ipc::open(d, "bench-sender").expect("node");
        std::thread::sleep(Duration::from_millis(500));
        sender(&ipc);
    }
    Some(receiving.join().expect("the receiver"))
}

fn receive<T: Stamp>(
    d: &pp_runtime::config::Deployment,
    topic: shared_types::names::Topic,
    frames: u64,
    seconds: f64,
) -> serde_json::Value {
    let ipc = Ipc::open(d, "bench-receiver").expect("node");
    let input = ipc.subscriber_as::<T>(topic).expect("subscriber");
    let waitset = ipc.waitset().expect("waitset");
    let _guard = waitset
        .attach_notification(input.listener())
        .expect("attach");
    let mut h = Histogram::<u64>::new_with_bounds(1, 3_600_000_000_000, 3).unwrap();
    let mut received = 0u64;
    let mut last = 0u64;
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while last < frames && Instant::now() < end {
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| iceoryx2::prelude::CallbackProgression::Continue,
            Duration::from_millis(100),
        );
        input
            .drain(|f| {
                let (seq, t) = f.get();
                let _ = h.record(monotonic_ns().saturating_sub(t).max(1));
                received += 1;
                last = last.max(seq);
            })
            .expect("receive");
    }
    let ms = |v: u64| v as f64 / 1e6;
    json!({
        "received": received,
        "p50_ms": ms(h.value_at_quantile(0.5)),
        "p99_ms": ms(h.value_at_quantile(0.99)),
        "max_ms": ms(h.max()),
    })
}
