//! `pp-gateway`: carries the topics that cross between this host and its peers
//! ([`pp_runtime::hosts`]), over Zenoh.
//!
//! Three threads. The service's loop (woken by the local topics that go out) sends their frames
//! to the peers. The inbound thread takes the peers' frames from the link's bounded queue and
//! publishes them here, each moved onto this host's clock, and refuses a frame from a peer
//! whose clock it does not know now: before the first exchange, and while the link is down,
//! nothing of the peer's passes for a frame of now. The clock thread asks each peer for its
//! clock at `clock_hz`.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::Receiver;
use hdrhistogram::Histogram;
use pp_gateway::GatewayConfig;
use pp_gateway::clock::{ClockFilter, PeerClock};
use pp_gateway::link::{
    Inbound, KeyNames, Link, LinkCounters, Meta, Route, Tls, ZenohLink, ZenohSettings,
};
use pp_gateway::ports::{self, Delivered, Outbound};
use pp_gateway::translate::{EpochMap, Keys, Localize, Refused, stamp_to_local};
use pp_runtime::hosts::{Direction, Topology};
use pp_runtime::ipc::Ipc;
use pp_runtime::{
    Beats, Health, Next, Result, RuntimeError, ServiceContext, ServiceSection, StopReason, Task,
    Wakes, Woke, exit_on_error, monotonic_ns, serve, termination_requested,
};
use shared_types::{ServiceCounters, ServiceId, ServiceState};
use zenoh::bytes::ZBytes;

fn main() {
    exit_on_error(ServiceId::Gateway, run);
}

/// How long the inbound thread waits for a frame before it looks at the stop flag again.
const INBOUND_WAIT: Duration = Duration::from_millis(20);

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<GatewayConfig>(ServiceId::Gateway)?;
    let Some(topology) = ctx.deployment.topology.clone() else {
        return Err(ctx.config_error(
            "hosts",
            "a gateway carries frames between hosts: the file has no [hosts.<name>] sections",
        ));
    };
    let settings = settings(&ctx, &cfg, &topology)?;
    let here = topology.local().name.clone();
    let (mut outbound, mut inbound) = (Vec::new(), Vec::new());
    for c in topology.crossings() {
        let peer = topology.hosts[c.peer].name.clone();
        match c.direction {
            // One route per topic out, whatever the number of peers reading it.
            Direction::Out if !outbound.iter().any(|r: &Route| r.topic == c.topic) => outbound
                .push(Route {
                    topic: c.topic,
                    host: here.clone(),
                }),
            Direction::Out => {}
            Direction::In => inbound.push(Route {
                topic: c.topic,
                host: peer,
            }),
        }
    }
    let keys = cell_keys(&ctx);
    let (sink, queue) = crossbeam_channel::bounded(cfg.queue);
    let link_counters = Arc::new(LinkCounters::default());
    let link = Arc::new(
        ZenohLink::open(
            &settings,
            KeyNames::new(&ctx.deployment.name),
            &here,
            &outbound,
            &inbound,
            sink,
            link_counters.clone(),
        )
        .map_err(|e| RuntimeError::Service(format!("gateway link: {e}")))?,
    );
    tracing::info!(
        host = %here,
        out = ?outbound.iter().map(|r| r.topic.as_str()).collect::<Vec<_>>(),
        inbound = ?inbound.iter().map(|r| format!("{}:{}", r.host, r.topic.as_str())).collect::<Vec<_>>(),
        tls = settings.tls.is_some(),
        "link open"
    );

    let clocks: Arc<Vec<PeerClock>> = Arc::new(
        (0..topology.hosts.len())
            .map(|_| PeerClock::default())
            .collect(),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let timeout_ns = (cfg.link_timeout_ms * 1e6) as u64;
    let clock_thread = {
        let (link, clocks, stop, topology) =
            (link.clone(), clocks.clone(), stop.clone(), topology.clone());
        let (period, window) = (
            Duration::from_secs_f64(1.0 / cfg.clock_hz),
            cfg.clock_window,
        );
        std::thread::Builder::new()
            .name("clock".into())
            .spawn(move || keep_time(&*link, &topology, &clocks, &stop, period, window))
            .map_err(|e| RuntimeError::failed("clock thread", e))?
    };
    let shared = Arc::new(Shared::default());
    let inbound_thread = {
        let (deployment, clocks, stop, shared, topology) = (
            ctx.deployment.clone(),
            clocks.clone(),
            stop.clone(),
            shared.clone(),
            topology.clone(),
        );
        let routes = inbound.clone();
        std::thread::Builder::new()
            .name("inbound".into())
            .spawn(move || {
                let r = carry_in(
                    &deployment,
                    &topology,
                    &routes,
                    &queue,
                    &clocks,
                    &keys,
                    timeout_ns,
                    &stop,
                    &shared,
                );
                if let Err(e) = &r {
                    tracing::error!(error = %e, "the inbound thread failed");
                    shared.failed.store(true, Ordering::Release);
                }
                r
            })
            .map_err(|e| RuntimeError::failed("inbound thread", e))?
    };

    let ports: Vec<Box<dyn Outbound>> = outbound
        .iter()
        .map(|r| ports::outbound(&ctx.ipc, r.topic))
        .collect::<Result<_>>()?;
    let mut gateway = Gateway {
        link,
        topology,
        clocks,
        shared,
        link_counters,
        timeout_ns,
        was_live: false,
        sent: 0,
        send_failed: 0,
        threads: Some((clock_thread, inbound_thread)),
        stop,
        routes: inbound,
        summary_path: cfg
            .summary_path
            .as_ref()
            .map(|p| p.display().to_string().replace("{host}", &here).into()),
        outbound,
    };
    serve(&ctx, cfg.realtime(), &ports, &mut gateway)?;
    Ok(())
}

/// The Zenoh settings of this host: its own address to listen on, its peers' to connect to,
/// and TLS with the hosts' certificates unless the file says `insecure`.
fn settings(
    ctx: &ServiceContext,
    cfg: &GatewayConfig,
    topology: &Topology,
) -> Result<ZenohSettings> {
    let local = topology.local();
    let connect = topology
        .peers()
        .map(|p| topology.hosts[p].address.to_string())
        .collect();
    if cfg.insecure {
        tracing::warn!(
            "gateway.insecure: the link to the peers is plain TCP, unauthenticated and without \
             access control; any host on the network can send frames to this one"
        );
        return Ok(ZenohSettings {
            listen: local.address.to_string(),
            connect,
            tls: None,
            access_control: None,
        });
    }
    let file = |p: &std::path::Path, key: String| -> Result<String> {
        std::fs::metadata(p).map_err(|e| ctx.config_error(key, format!("{}: {e}", p.display())))?;
        Ok(p.display().to_string())
    };
    let ca = file(
        cfg.ca_certificate.as_deref().expect("validated"),
        "gateway.ca_certificate".into(),
    )?;
    let key = |what: &str| format!("hosts.{}.{what}", local.name);
    let (Some(cert), Some(pkey)) = (&local.section.certificate, &local.section.private_key) else {
        return Err(ctx.config_error(
            key("certificate"),
            "expected this host's certificate and private_key (PEM), or [gateway] insecure = true",
        ));
    };
    Ok(ZenohSettings {
        listen: local.address.to_string(),
        connect,
        tls: Some(Tls {
            ca,
            certificate: file(cert, key("certificate"))?,
            private_key: file(pkey, key("private_key"))?,
        }),
        access_control: Some(pp_gateway::link::access_control(
            &KeyNames::new(&ctx.deployment.name),
            topology,
        )),
    })
}

/// The keys of the cell's signers that this host holds: a signed frame of a signer without a
/// key here is refused.
fn cell_keys(ctx: &ServiceContext) -> Keys {
    Keys::new(
        ServiceId::ALL
            .into_iter()
            .filter_map(|id| {
                pp_runtime::auth::load_key(&ctx.deployment, id)
                    .ok()
                    .map(|k| (id, k))
            })
            .collect(),
    )
}

/// The clock thread: one exchange with each peer per period, until the stop flag.
fn keep_time(
    link: &impl Link,
    topology: &Topology,
    clocks: &[PeerClock],
    stop: &AtomicBool,
    period: Duration,
    window: usize,
) {
    let mut filters: Vec<ClockFilter> = (0..topology.hosts.len())
        .map(|_| ClockFilter::new(window))
        .collect();
    let mut next = std::time::Instant::now();
    while !stop.load(Ordering::Acquire) && !termination_requested() {
        for p in topology.peers() {
            if let Some(s) = link.ask_clock(&topology.hosts[p].name, 2 * period)
                && filters[p].push(s)
                && let Some(o) = filters[p].estimate()
            {
                clocks[p].set(o, monotonic_ns());
            }
        }
        next += period;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

/// What the inbound thread counts, read by the service's heartbeat.
#[derive(Default)]
struct Shared {
    received: AtomicU64,
    refused: AtomicU64,
    unsynchronised: AtomicU64,
    resyncs: AtomicU64,
    failed: AtomicBool,
}

/// What the inbound thread measured, per route.
struct RouteStats {
    published: u64,
    refused_unsigned: u64,
    refused_wrong_host: u64,
    wrong_size: u64,
    unsynchronised: u64,
    /// One hop: from the sending gateway's send to this host's publication, on this clock.
    hop_ns: Histogram<u64>,
}

/// The inbound thread: the peers' frames, published here.
#[allow(clippy::too_many_arguments)]
fn carry_in(
    deployment: &pp_runtime::config::Deployment,
    topology: &Topology,
    routes: &[Route],
    queue: &Receiver<Inbound<ZBytes>>,
    clocks: &[PeerClock],
    keys: &Keys,
    timeout_ns: u64,
    stop: &AtomicBool,
    shared: &Shared,
) -> Result<Vec<RouteStats>> {
    let ipc = Ipc::open(deployment, "gateway-inbound")?;
    let mut ports = Vec::new();
    for r in routes {
        ports.push(ports::inbound::<ZBytes>(&ipc, r.topic)?);
    }
    let peer_of: Vec<usize> = routes
        .iter()
        .map(|r| {
            topology
                .hosts
                .iter()
                .position(|h| h.name == r.host)
                .expect("a route's host is a host")
        })
        .collect();
    let mut stats: Vec<RouteStats> = routes
        .iter()
        .map(|_| RouteStats {
            published: 0,
            refused_unsigned: 0,
            refused_wrong_host: 0,
            wrong_size: 0,
            unsynchronised: 0,
            hop_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("histogram bounds"),
        })
        .collect();
    let mut epochs = vec![0u64; routes.len()];
    let mut peer_epochs: Vec<EpochMap> =
        topology.hosts.iter().map(|_| EpochMap::default()).collect();
    let mut warned_unsynchronised = false;
    while !stop.load(Ordering::Acquire) && !termination_requested() {
        let Ok(frame) = queue.recv_timeout(INBOUND_WAIT) else {
            continue;
        };
        let r = frame.route;
        let peer = peer_of[r];
        shared.received.fetch_add(1, Ordering::Relaxed);
        let Some(offset) = clocks[peer].offset_if_live(monotonic_ns(), timeout_ns) else {
            stats[r].unsynchronised += 1;
            shared.unsynchronised.fetch_add(1, Ordering::Relaxed);
            if !warned_unsynchronised {
                warned_unsynchronised = true;
                tracing::warn!(
                    peer = %topology.hosts[peer].name,
                    "frames from a peer whose clock is not known now: not published (counted)"
                );
            }
            continue;
        };
        let host = &topology.hosts[peer];
        let from_host = |s: ServiceId| host.services.contains(&s);
        let mut l = Localize {
            offset_ns: offset,
            epochs: &mut peer_epochs[peer],
        };
        match ports[r].deliver(&frame.payload, &mut l, keys, &from_host)? {
            Delivered::Published(epoch) => {
                stats[r].published += 1;
                if epochs[r] != 0
                    && epochs[r] != epoch
                    && routes[r].topic != shared_types::names::Topic::Heartbeat
                {
                    shared.resyncs.fetch_add(1, Ordering::Relaxed);
                }
                epochs[r] = epoch;
                let sent = stamp_to_local(frame.meta.sent_ns, offset);
                let _ = stats[r]
                    .hop_ns
                    .record(monotonic_ns().saturating_sub(sent).max(1));
            }
            Delivered::Refused(why) => {
                shared.refused.fetch_add(1, Ordering::Relaxed);
                match why {
                    Refused::NotSigned => stats[r].refused_unsigned += 1,
                    Refused::WrongHost => stats[r].refused_wrong_host += 1,
                }
            }
            Delivered::WrongSize => {
                shared.refused.fetch_add(1, Ordering::Relaxed);
                stats[r].wrong_size += 1;
            }
        }
    }
    Ok(stats)
}

/// The clock thread and the inbound thread, joined as the service ends.
type Threads = (JoinHandle<()>, JoinHandle<Result<Vec<RouteStats>>>);

struct Gateway {
    link: Arc<ZenohLink>,
    topology: Topology,
    clocks: Arc<Vec<PeerClock>>,
    shared: Arc<Shared>,
    link_counters: Arc<LinkCounters>,
    timeout_ns: u64,
    /// Whether every peer answered at the last heartbeat (for the log's line on a change).
    was_live: bool,
    sent: u64,
    send_failed: u64,
    threads: Option<Threads>,
    stop: Arc<AtomicBool>,
    routes: Vec<Route>,
    outbound: Vec<Route>,
    summary_path: Option<std::path::PathBuf>,
}

impl Gateway {
    /// Whether every peer answered its clock request lately.
    fn peers_live(&self) -> bool {
        let now = monotonic_ns();
        self.topology.peers().all(|p| {
            self.clocks[p]
                .offset_if_live(now, self.timeout_ns)
                .is_some()
        })
    }

    fn summary(&self, stats: &[RouteStats]) -> serde_json::Value {
        let peers: Vec<serde_json::Value> = self
            .topology
            .peers()
            .map(|p| {
                let est = self.clocks[p].estimate();
                serde_json::json!({
                    "host": self.topology.hosts[p].name,
                    "clock_offset_ns": est.map(|o| o.offset_ns),
                    "clock_uncertainty_ns": est.map(|o| o.uncertainty_ns),
                    "clock_samples": self.clocks[p].samples(),
                })
            })
            .collect();
        let inbound: Vec<serde_json::Value> = self
            .routes
            .iter()
            .zip(stats)
            .map(|(r, s)| {
                let ms = |q: f64| s.hop_ns.value_at_quantile(q) as f64 / 1e6;
                serde_json::json!({
                    "from": r.host,
                    "topic": r.topic.as_str(),
                    "published": s.published,
                    "refused_unsigned": s.refused_unsigned,
                    "refused_wrong_host": s.refused_wrong_host,
                    "wrong_size": s.wrong_size,
                    "unsynchronised": s.unsynchronised,
                    "hop_ms": { "p50": ms(0.5), "p99": ms(0.99), "max": s.hop_ns.max() as f64 / 1e6 },
                })
            })
            .collect();
        let c = &self.link_counters;
        serde_json::json!({
            "host": self.topology.local().name,
            "peers": peers,
            "outbound": self.outbound.iter().map(|r| r.topic.as_str()).collect::<Vec<_>>(),
            "sent": self.sent,
            "send_failed": self.send_failed,
            "inbound": inbound,
            "other_layout": c.other_layout.load(Ordering::Relaxed),
            "malformed": c.malformed.load(Ordering::Relaxed),
            "queue_full": c.queue_full.load(Ordering::Relaxed),
            "send_pool_exhausted": self.link.pool_exhausted(),
        })
    }
}

impl Task for Gateway {
    type Inputs = Vec<Box<dyn Outbound>>;
    type Wake = usize;

    fn wakes<'i>(&self, inputs: &'i Self::Inputs, wakes: &mut Wakes<'i, usize>) {
        for (i, port) in inputs.iter().enumerate() {
            port.attach(wakes, i);
        }
    }

    fn on_wake(
        &mut self,
        inputs: &Self::Inputs,
        woke: Woke<usize>,
        _beats: &mut Beats<'_>,
    ) -> Result<Next> {
        match woke {
            Woke::Task(route) => {
                let local = &self.topology.local().services;
                // The heartbeats of this host's services (a peer's, published here by the
                // inbound thread, stay: `sent_from_here`).
                let here = |s: ServiceId| local.contains(&s);
                let (link, sent, failed) = (&self.link, &mut self.sent, &mut self.send_failed);
                inputs[route].drain(&here, &mut |bytes, epoch| {
                    let meta = Meta {
                        epoch,
                        sent_ns: monotonic_ns(),
                    };
                    match link.send(route, bytes, meta) {
                        Ok(()) => *sent += 1,
                        Err(_) => *failed += 1,
                    }
                })?;
            }
            Woke::Heartbeat => {
                if self.shared.failed.load(Ordering::Acquire) {
                    return Err(RuntimeError::Service(
                        "the inbound thread failed (see the log)".into(),
                    ));
                }
                let live = self.peers_live();
                if live != self.was_live {
                    self.was_live = live;
                    if live {
                        tracing::info!("every peer answers: the link is up");
                    } else {
                        tracing::warn!(
                            timeout_ms = self.timeout_ns as f64 / 1e6,
                            "a peer is silent: the link is down (Faulted, the watchdog holds)"
                        );
                    }
                }
            }
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        let s = &self.shared;
        let c = &self.link_counters;
        let counters = ServiceCounters {
            handled: self.sent + s.received.load(Ordering::Relaxed),
            rejected: s.refused.load(Ordering::Relaxed)
                + s.unsynchronised.load(Ordering::Relaxed)
                + c.other_layout.load(Ordering::Relaxed)
                + c.malformed.load(Ordering::Relaxed),
            clamped: 0,
            late: self.send_failed + c.queue_full.load(Ordering::Relaxed),
            resyncs: s.resyncs.load(Ordering::Relaxed),
        };
        // A silent peer is a fault, not a degradation: its key points and heartbeats stop, and
        // the watchdog holds at this at once (`link_timeout_ms` after the peer's last answer),
        // not only once its heartbeat timeout for the remote services has run out.
        if self.peers_live() {
            Health::of(ServiceState::Running, shared_types::NO_CYCLE, counters)
        } else {
            Health {
                fault: shared_types::gateway_faults::PEER_SILENT,
                ..Health::of(ServiceState::Faulted, shared_types::NO_CYCLE, counters)
            }
        }
    }

    fn finish(&mut self, _inputs: &Self::Inputs, _reason: StopReason) -> Result<()> {
        self.stop.store(true, Ordering::Release);
        let Some((clock, inbound)) = self.threads.take() else {
            return Ok(());
        };
        let _ = clock.join();
        let stats = match inbound.join() {
            Ok(r) => r?,
            Err(_) => return Err(RuntimeError::Service("the inbound thread panicked".into())),
        };
        let summary = self.summary(&stats);
        tracing::info!(summary = %summary, "gateway summary");
        if let Some(path) = &self.summary_path {
            std::fs::write(
                path,
                serde_json::to_string_pretty(&summary).unwrap_or_default(),
            )
            .map_err(|e| RuntimeError::Io {
                path: path.clone(),
                source: e,
            })?;
        }
        Ok(())
    }
}
