//! The three transports, each as a publisher (in the parent process) and a subscriber (in a
//! child process woken by its transport: an iceoryx2 listener in a WaitSet, a blocking read on
//! the socket, a blocking ZeroMQ receive).

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::time::Duration;

use iceoryx2::prelude::*;
use pp_runtime::config::Deployment;
use pp_runtime::ipc::{FramePublisher, Ipc, Qos};
use pp_runtime::monotonic_ns;
use shared_types::DeploymentName;

use crate::payload::{Stamped, stamp_of, write_stamp};

/// Idle time after which a subscriber gives up waiting for more messages.
pub const IDLE: Duration = Duration::from_secs(3);

const BENCH_QOS: Qos = Qos {
    max_publishers: 1,
    max_subscribers: 1,
    buffer: 8,
    history: 0,
    max_nodes: 4,
};

/// Latencies in nanoseconds of the messages with `seq >= warmup`, until `last` arrives.
pub struct Recorder {
    pub latencies_ns: Vec<u64>,
    warmup: u64,
    last: u64,
    pub done: bool,
}

impl Recorder {
    pub fn new(warmup: u64, last: u64) -> Self {
        Recorder {
            latencies_ns: Vec::with_capacity((last - warmup + 1) as usize),
            warmup,
            last,
            done: false,
        }
    }

    pub fn record(&mut self, seq: u64, t_send_ns: u64, now_ns: u64) {
        if seq >= self.warmup {
            self.latencies_ns
                .push(now_ns.saturating_sub(t_send_ns).max(1));
        }
        if seq >= self.last {
            self.done = true;
        }
    }
}

pub fn iox_deployment(name: &str) -> Deployment {
    Deployment {
        name: DeploymentName::new(name).expect("bench deployment name"),
        control_rate_hz: 6.0,
        heartbeat_hz: 50.0,
        cycle_deadline: std::time::Duration::from_secs_f64(1.0 / 6.0),
        iceoryx2_root: None,
        shm_dir: None,
        state_dir: std::env::temp_dir().join("pointpolicy-bench-state"),
        key_dir: None,
        config_path: "ipc-bench".into(),
        topology: None,
    }
}

pub struct IoxPublisher<T: Stamped> {
    _ipc: Ipc,
    out: FramePublisher<T>,
}

impl<T: Stamped> IoxPublisher<T> {
    pub fn new(deployment: &str, service: &str) -> Self {
        let ipc = Ipc::open(&iox_deployment(deployment), "bench-pub").expect("iceoryx2 node");
        let out = ipc
            .publisher_on::<T>(service, &BENCH_QOS)
            .expect("iceoryx2 publisher");
        IoxPublisher { _ipc: ipc, out }
    }

    /// Loans a sample, stamps it and sends it: the payload itself is produced in place.
    pub fn send(&mut self, seq: u64) {
        self.out
            .publish_in_place(|p| {
                p.set_stamp(seq, monotonic_ns());
                true
            })
            .expect("iceoryx2 send");
    }
}

/// `endpoint`: `<deployment>/<service name>`.
pub fn iox_subscribe<T: Stamped>(endpoint: &str, rec: &mut Recorder, ready: impl FnOnce()) {
    let (deployment, service) = endpoint.split_once('/').expect("deployment/service");
    let ipc = Ipc::open(&iox_deployment(deployment), "bench-sub").expect("iceoryx2 node");
    let sub = ipc
        .subscriber_on::<T>(service, &BENCH_QOS)
        .expect("iceoryx2 subscriber");
    let ws = ipc.waitset().expect("waitset");
    let guard = ws.attach_notification(sub.listener()).expect("attach");
    ready();

    while !rec.done {
        let mut woke = false;
        ws.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&guard) {
                    woke = true;
                    sub.drain(|p| {
                        let (seq, t) = p.stamp();
                        rec.record(seq, t, monotonic_ns());
                    })
                    .expect("receive");
                }
                CallbackProgression::Continue
            },
            IDLE,
        )
        .expect("wait");
        if !woke {
            break;
        }
    }
}

pub struct UdsPublisher {
    stream: UnixStream,
    buf: Vec<u8>,
}

impl UdsPublisher {
    pub fn accept(listener: UnixListener, bytes: usize) -> Self {
        let (stream, _) = listener.accept().expect("accept");
        UdsPublisher {
            stream,
            buf: vec![0x5a; bytes],
        }
    }

    /// Stamps the ready buffer and writes all of it: the copy through the kernel is the point.
    pub fn send(&mut self, seq: u64) {
        write_stamp(&mut self.buf, seq, monotonic_ns());
        self.stream.write_all(&self.buf).expect("uds write");
    }
}

pub fn uds_subscribe(path: &str, bytes: usize, rec: &mut Recorder, ready: impl FnOnce()) {
    let mut stream = UnixStream::connect(path).expect("uds connect");
    stream.set_read_timeout(Some(IDLE)).expect("timeout");
    let mut buf = vec![0u8; bytes];
    ready();
    while !rec.done {
        if stream.read_exact(&mut buf).is_err() {
            break;
        }
        let (seq, t) = stamp_of(&buf);
        rec.record(seq, t, monotonic_ns());
    }
}

pub struct ZmqPublisher {
    _ctx: zmq::Context,
    socket: zmq::Socket,
    buf: Vec<u8>,
}

impl ZmqPublisher {
    pub fn bind(endpoint: &str, bytes: usize) -> Self {
        let ctx = zmq::Context::new();
        let socket = ctx.socket(zmq::PUB).expect("zmq PUB");
        socket.bind(endpoint).expect("zmq bind");
        ZmqPublisher {
            _ctx: ctx,
            socket,
            buf: vec![0x5a; bytes],
        }
    }

    pub fn send(&mut self, seq: u64) {
        write_stamp(&mut self.buf, seq, monotonic_ns());
        self.socket.send(&self.buf[..], 0).expect("zmq send");
    }
}

pub fn zmq_subscribe(endpoint: &str, bytes: usize, rec: &mut Recorder, ready: impl FnOnce()) {
    let ctx = zmq::Context::new();
    let socket = ctx.socket(zmq::SUB).expect("zmq SUB");
    socket.connect(endpoint).expect("zmq connect");
    socket.set_subscribe(b"").expect("subscribe");
    socket
        .set_rcvtimeo(IDLE.as_millis() as i32)
        .expect("rcvtimeo");
    let mut buf = vec![0u8; bytes];
    ready();
    while !rec.done {
        match socket.recv_into(&mut buf, 0) {
            Ok(n) if n >= 16 => {
                let (seq, t) = stamp_of(&buf);
                rec.record(seq, t, monotonic_ns());
            }
            _ => break,
        }
    }
}
