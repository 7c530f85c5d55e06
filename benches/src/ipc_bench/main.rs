//! `ipc-bench`: one-way latency of iceoryx2 (the runtime's ports) against a Unix domain socket
//! carrying a copy and ZeroMQ PUB/SUB (the reference Python stack's transport), for 64 B, 4 KiB,
//! a `KeypointFrame` and a `StereoFrame` (1.8 MB). A publisher (this process, CPU 0) and a
//! subscriber (a child process, CPU 1) woken by its transport; latency = receive time minus the
//! send stamp carried in the message, both `CLOCK_MONOTONIC`.
//!
//! Every process gets the runtime's real-time set-up (memory locked, `SCHED_FIFO` 80 where
//! permitted, pinned CPU, `/dev/cpu_dma_latency` 0), the same for all transports. A timer
//! wake-up row measures the machine's own scheduling floor in the same run.
//!
//! ```text
//! cargo run --release -p pp_benches --bin ipc-bench -- [--messages 3000] [--rounds 3] [--json target/bench/ipc.json] [--check]
//! ```

mod payload;
mod transport;

use std::io::{BufRead, BufReader};
use std::os::unix::net::UnixListener;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand, ValueEnum};
use hdrhistogram::Histogram;
use payload::{Blob4k, Blob64, Stamped};
use serde_json::json;
use shared_types::{KeypointFrame, StereoFrame};
use transport::*;

#[derive(Parser)]
#[command(name = "ipc-bench")]
struct Cli {
    #[command(subcommand)]
    role: Option<Role>,
    /// Messages per payload and transport over all rounds (a third of it for StereoFrame).
    #[arg(long, default_value_t = 3000)]
    messages: u64,
    /// Rounds: every (payload, transport) pair runs once per round, so that a noisy stretch of
    /// the machine falls on all transports alike.
    #[arg(long, default_value_t = 3)]
    rounds: u64,
    /// Where to write the results.
    #[arg(long, default_value = "target/bench/ipc.json")]
    json: PathBuf,
    /// Exit 1 unless the foundation issue's goals hold (StereoFrame p99 20x below both peers,
    /// iceoryx2 p50 within 2x from 64 B to StereoFrame).
    #[arg(long)]
    check: bool,
}

#[derive(Subcommand)]
enum Role {
    /// (internal) the subscriber process.
    Sub {
        #[arg(long)]
        transport: Transport,
        #[arg(long)]
        payload: Payload,
        #[arg(long)]
        endpoint: String,
        #[arg(long)]
        warmup: u64,
        #[arg(long)]
        last: u64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Transport {
    Iceoryx2,
    Uds,
    Zeromq,
}

impl Transport {
    fn label(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2 (zero-copy)",
            Transport::Uds => "unix socket (copy)",
            Transport::Zeromq => "zeromq pub/sub",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Payload {
    B64,
    K4,
    Keypoint,
    Stereo,
}

impl Payload {
    const ALL: [Payload; 4] = [
        Payload::B64,
        Payload::K4,
        Payload::Keypoint,
        Payload::Stereo,
    ];

    fn bytes(self) -> usize {
        match self {
            Payload::B64 => size_of::<Blob64>(),
            Payload::K4 => size_of::<Blob4k>(),
            Payload::Keypoint => size_of::<KeypointFrame>(),
            Payload::Stereo => size_of::<StereoFrame>(),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Payload::B64 => Blob64::NAME,
            Payload::K4 => Blob4k::NAME,
            Payload::Keypoint => KeypointFrame::NAME,
            Payload::Stereo => StereoFrame::NAME,
        }
    }

    /// Send period: fast enough for statistics, slow enough that a 1.8 MB copy never queues.
    fn period(self) -> Duration {
        match self {
            Payload::Stereo => Duration::from_millis(4),
            _ => Duration::from_millis(1),
        }
    }
}

fn realtime_setup(cpu: usize) {
    let n = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let cfg = pp_runtime::realtime::RealtimeConfig {
        lock_memory: true,
        fifo_priority: Some(80),
        cpus: if n >= 2 { vec![cpu % n] } else { Vec::new() },
        cpu_dma_latency_us: Some(0),
    };
    for w in pp_runtime::realtime::apply(&cfg).warnings {
        eprintln!("ipc-bench: {w}");
    }
}

fn main() {
    let cli = Cli::parse();
    match cli.role {
        Some(Role::Sub {
            transport,
            payload,
            endpoint,
            warmup,
            last,
        }) => subscriber(transport, payload, &endpoint, warmup, last),
        None => orchestrate(cli.messages, cli.rounds.max(1), &cli.json, cli.check),
    }
}

fn subscriber(transport: Transport, payload: Payload, endpoint: &str, warmup: u64, last: u64) {
    realtime_setup(1);
    let mut rec = Recorder::new(warmup, last);
    let ready = || println!("ready");
    let bytes = payload.bytes();
    match (transport, payload) {
        (Transport::Iceoryx2, Payload::B64) => iox_subscribe::<Blob64>(endpoint, &mut rec, ready),
        (Transport::Iceoryx2, Payload::K4) => iox_subscribe::<Blob4k>(endpoint, &mut rec, ready),
        (Transport::Iceoryx2, Payload::Keypoint) => {
            iox_subscribe::<KeypointFrame>(endpoint, &mut rec, ready)
        }
        (Transport::Iceoryx2, Payload::Stereo) => {
            iox_subscribe::<StereoFrame>(endpoint, &mut rec, ready)
        }
        (Transport::Uds, _) => uds_subscribe(endpoint, bytes, &mut rec, ready),
        (Transport::Zeromq, _) => zmq_subscribe(endpoint, bytes, &mut rec, ready),
    }
    println!("{}", json!({ "latencies_ns": rec.latencies_ns }));
}

enum Publisher {
    Iox64(IoxPublisher<Blob64>),
    Iox4k(IoxPublisher<Blob4k>),
    IoxKeypoint(IoxPublisher<KeypointFrame>),
    IoxStereo(Box<IoxPublisher<StereoFrame>>),
    Uds(UdsPublisher),
    Zmq(ZmqPublisher),
}

impl Publisher {
    fn send(&mut self, seq: u64) {
        match self {
            Publisher::Iox64(p) => p.send(seq),
            Publisher::Iox4k(p) => p.send(seq),
            Publisher::IoxKeypoint(p) => p.send(seq),
            Publisher::IoxStereo(p) => p.send(seq),
            Publisher::Uds(p) => p.send(seq),
            Publisher::Zmq(p) => p.send(seq),
        }
    }
}

fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("histogram bounds")
}

/// The iceoryx2 deployment of this benchmark run (one domain, removed at the end).
fn bench_deployment() -> String {
    format!("bench{}", std::process::id())
}

fn iox_publisher<T: Stamped>(endpoint: &str) -> IoxPublisher<T> {
    let (deployment, service) = endpoint.split_once('/').expect("deployment/service");
    IoxPublisher::new(deployment, service)
}

/// One (payload, transport) run: a subscriber process, `messages` measured sends after a
/// warm-up. Returns the latencies and how many were sent.
fn one_run(k: usize, transport: Transport, payload: Payload, messages: u64) -> (Vec<u64>, u64) {
    let warmup = (messages / 10).max(20);
    let last = warmup + messages - 1;
    let pid = std::process::id();
    let endpoint = match transport {
        Transport::Iceoryx2 => format!("{}/pointpolicy-bench/run{k}", bench_deployment()),
        Transport::Uds => format!("/tmp/ppbench-{pid}-{k}.sock"),
        Transport::Zeromq => format!("ipc:///tmp/ppbench-{pid}-{k}.zmq"),
    };
    // The publisher side exists before the subscriber starts.
    let mut listener = None;
    let mut publisher = match (transport, payload) {
        (Transport::Iceoryx2, Payload::B64) => Some(Publisher::Iox64(iox_publisher(&endpoint))),
        (Transport::Iceoryx2, Payload::K4) => Some(Publisher::Iox4k(iox_publisher(&endpoint))),
        (Transport::Iceoryx2, Payload::Keypoint) => {
            Some(Publisher::IoxKeypoint(iox_publisher(&endpoint)))
        }
        (Transport::Iceoryx2, Payload::Stereo) => {
            Some(Publisher::IoxStereo(Box::new(iox_publisher(&endpoint))))
        }
        (Transport::Uds, _) => {
            let _ = std::fs::remove_file(&endpoint);
            listener = Some(UnixListener::bind(&endpoint).expect("uds bind"));
            None
        }
        (Transport::Zeromq, _) => Some(Publisher::Zmq(ZmqPublisher::bind(
            &endpoint,
            payload.bytes(),
        ))),
    };
    let exe = std::env::current_exe().expect("own path");
    let mut child = Command::new(exe)
        .args(["sub", "--transport"])
        .arg(transport.to_possible_value().expect("value").get_name())
        .arg("--payload")
        .arg(payload.to_possible_value().expect("value").get_name())
        .args([
            "--endpoint",
            &endpoint,
            "--warmup",
            &warmup.to_string(),
            "--last",
            &last.to_string(),
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start subscriber");
    let mut out = BufReader::new(child.stdout.take().expect("piped"));
    if let Some(l) = listener {
        publisher = Some(Publisher::Uds(UdsPublisher::accept(l, payload.bytes())));
    }
    let mut line = String::new();
    out.read_line(&mut line).expect("subscriber ready");
    assert_eq!(line.trim(), "ready", "subscriber did not start");
    // ZeroMQ's slow joiner: the subscription needs a moment to reach the publisher.
    std::thread::sleep(Duration::from_millis(300));
    let mut publisher = publisher.expect("publisher");
    let mut due = Instant::now();
    for seq in 0..=last {
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        publisher.send(seq);
        // After an oversleep, go on from now: a catch-up burst would measure queueing, not
        // the transport.
        due = (due + payload.period()).max(Instant::now());
    }
    line.clear();
    out.read_line(&mut line).expect("subscriber result");
    let _ = child.wait();
    drop(publisher);
    if transport == Transport::Uds {
        let _ = std::fs::remove_file(&endpoint);
    }
    let r: serde_json::Value = serde_json::from_str(line.trim())
        .unwrap_or_else(|e| panic!("subscriber result {line:?}: {e}"));
    let lat = r["latencies_ns"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
        .unwrap_or_default();
    (lat, messages)
}

/// The machine's own floor: how late a 1 ms sleep wakes, with the same real-time set-up.
fn timer_floor(samples: u64) -> Histogram<u64> {
    let mut h = new_histogram();
    for _ in 0..samples {
        let t = Instant::now();
        std::thread::sleep(Duration::from_millis(1));
        let late = t.elapsed().saturating_sub(Duration::from_millis(1));
        let _ = h.record((late.as_nanos() as u64).max(1));
    }
    h
}

struct Row {
    what: String,
    bytes: usize,
    transport: &'static str,
    sent: u64,
    hist: Histogram<u64>,
}

impl Row {
    fn us(&self, q: f64) -> f64 {
        self.hist.value_at_quantile(q) as f64 / 1000.0
    }
}

fn orchestrate(messages: u64, rounds: u64, json_path: &PathBuf, check: bool) {
    realtime_setup(0);
    let started = Instant::now();
    let floor = timer_floor(messages.clamp(50, 1000));
    let pairs: Vec<(Payload, Transport)> = Payload::ALL
        .iter()
        .flat_map(|p| [Transport::Iceoryx2, Transport::Uds, Transport::Zeromq].map(|t| (*p, t)))
        .collect();
    let mut hists: Vec<(Histogram<u64>, u64)> =
        pairs.iter().map(|_| (new_histogram(), 0)).collect();
    let mut k = 0;
    for _ in 0..rounds {
        for (i, (payload, transport)) in pairs.iter().enumerate() {
            k += 1;
            let n = if *payload == Payload::Stereo {
                messages / 3
            } else {
                messages
            };
            let (lat, sent) = one_run(k, *transport, *payload, (n / rounds).max(30));
            for l in lat {
                let _ = hists[i].0.record(l);
            }
            hists[i].1 += sent;
        }
    }
    let mut rows: Vec<Row> = pairs
        .iter()
        .zip(hists)
        .map(|((p, t), (hist, sent))| Row {
            what: p.name().into(),
            bytes: p.bytes(),
            transport: t.label(),
            sent,
            hist,
        })
        .collect();
    rows.push(Row {
        what: "timer wake-up".into(),
        bytes: 0,
        transport: "(machine floor)",
        sent: floor.len(),
        hist: floor,
    });

    println!(
        "\nipc-bench: one-way latency, publisher CPU 0, subscriber process CPU 1, {rounds} rounds ({:.0} s)",
        started.elapsed().as_secs_f64()
    );
    println!(
        "{:<14} {:>9}  {:<21} {:>11} {:>9} {:>9} {:>9} {:>9}",
        "payload", "bytes", "transport", "recv/sent", "p50 us", "p99 us", "p99.9 us", "max us"
    );
    for r in &rows {
        println!(
            "{:<14} {:>9}  {:<21} {:>11} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            r.what,
            r.bytes,
            r.transport,
            format!("{}/{}", r.hist.len(), r.sent),
            r.us(0.5),
            r.us(0.99),
            r.us(0.999),
            r.hist.max() as f64 / 1000.0
        );
    }
    let find = |p: Payload, t: Transport| {
        rows.iter()
            .find(|r| r.what == p.name() && r.transport == t.label())
            .expect("row")
    };
    let iox_stereo = find(Payload::Stereo, Transport::Iceoryx2);
    let uds_ratio = find(Payload::Stereo, Transport::Uds).us(0.99) / iox_stereo.us(0.99);
    let zmq_ratio = find(Payload::Stereo, Transport::Zeromq).us(0.99) / iox_stereo.us(0.99);
    let p50_ratio = iox_stereo.us(0.5) / find(Payload::B64, Transport::Iceoryx2).us(0.5);
    let all_received = rows.iter().all(|r| !r.hist.is_empty());
    let ok_p99 = uds_ratio >= 20.0 && zmq_ratio >= 20.0;
    let ok_p50 = p50_ratio <= 2.0;
    let verdict = |ok| if ok { "PASS" } else { "FAIL" };
    println!(
        "\nStereoFrame p99: unix socket / iceoryx2 = {uds_ratio:.1}x, zeromq / iceoryx2 = {zmq_ratio:.1}x (goal >= 20x): {}",
        verdict(ok_p99)
    );
    println!(
        "iceoryx2 p50 StereoFrame / 64 B = {p50_ratio:.2}x (goal <= 2x): {}",
        verdict(ok_p50)
    );

    let json = json!({
        "bench": "ipc",
        "rounds": rounds,
        "seconds": started.elapsed().as_secs_f64(),
        "rows": rows.iter().map(|r| json!({
            "payload": r.what, "bytes": r.bytes, "transport": r.transport, "received": r.hist.len(), "sent": r.sent,
            "p50_us": r.us(0.5), "p99_us": r.us(0.99), "p999_us": r.us(0.999), "max_us": r.hist.max() as f64 / 1000.0,
        })).collect::<Vec<_>>(),
        "stereo_p99_ratio_uds": uds_ratio,
        "stereo_p99_ratio_zmq": zmq_ratio,
        "iceoryx2_p50_ratio_stereo_to_64b": p50_ratio,
        "goals_met": ok_p99 && ok_p50,
    });
    if let Some(dir) = json_path.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    std::fs::write(
        json_path,
        serde_json::to_string_pretty(&json).expect("json"),
    )
    .expect("write json");
    println!("results: {}", json_path.display());
    if !all_received || (check && !(ok_p99 && ok_p50)) {
        std::process::exit(1);
    }
}
