//! The gateway's side of the network, behind one trait ([`Link`]) so that another transport
//! (iceoryx2's own Zenoh tunnel, once published for its 0.10) can take its place.
//!
//! On Zenoh, each frame travels as its bytes (no re-encoding) under the key
//! `pointpolicy/<deployment>/<host>/<topic>/<layout>`: the host that published it, and the
//! fingerprint of its layout in hex ([`shared_types::layout`]). A gateway subscribes to its
//! peers' topics with any layout and refuses by name, undecoded, a frame whose layout is not
//! its own. The attachment carries the publisher's epoch and the sending gateway's clock at
//! sending ([`Meta`]). Each host answers clock requests at `pointpolicy/<deployment>/<host>/clock`.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crossbeam_channel::Sender;
use shared_types::DeploymentName;
use shared_types::names::Topic;
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::internal::buffers::{ZBuf, ZSliceBuffer};
use zenoh::qos::{CongestionControl, Priority};

use crate::clock::ClockSample;

/// What travels beside a frame's bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Meta {
    /// The epoch of the frame's publisher.
    pub epoch: u64,
    /// The sending gateway's `CLOCK_MONOTONIC` as it sent the frame.
    pub sent_ns: u64,
}

impl Meta {
    pub const BYTES: usize = 16;

    pub fn to_bytes(self) -> [u8; Self::BYTES] {
        let mut b = [0u8; Self::BYTES];
        b[..8].copy_from_slice(&self.epoch.to_le_bytes());
        b[8..].copy_from_slice(&self.sent_ns.to_le_bytes());
        b
    }

    pub fn from_bytes(b: &[u8]) -> Option<Meta> {
        if b.len() != Self::BYTES {
            return None;
        }
        let word = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
        Some(Meta {
            epoch: word(0),
            sent_ns: word(8),
        })
    }
}

/// The fingerprint of the layout of `topic`'s frames, as this build has it.
pub fn layout_of(topic: Topic) -> u64 {
    let frame = pp_runtime::contract::frame_of(topic);
    shared_types::layout::all_frame_layouts()
        .into_iter()
        .find(|l| l.frame == frame)
        .map(|l| l.fingerprint())
        .expect("every topic's frame has a layout")
}

/// The key expressions of a deployment, in one place.
#[derive(Debug, Clone)]
pub struct KeyNames {
    deployment: String,
}

impl KeyNames {
    pub fn new(deployment: &DeploymentName) -> KeyNames {
        KeyNames {
            deployment: deployment.as_str().to_owned(),
        }
    }

    /// Where `host` publishes `topic`'s frames of layout `layout`.
    pub fn frames(&self, host: &str, topic: Topic, layout: u64) -> String {
        format!(
            "pointpolicy/{}/{host}/{}/{layout:016x}",
            self.deployment,
            topic.as_str()
        )
    }

    /// `topic`'s frames from `host`, whatever their layout.
    pub fn frames_any_layout(&self, host: &str, topic: Topic) -> String {
        format!(
            "pointpolicy/{}/{host}/{}/*",
            self.deployment,
            topic.as_str()
        )
    }

    /// Where `host`'s gateway answers for its clock.
    pub fn clock(&self, host: &str) -> String {
        format!("pointpolicy/{}/{host}/clock", self.deployment)
    }
}

/// A frame received from a peer, not yet published here.
pub trait Payload: Send + 'static {
    /// Bytes of the frame.
    fn size(&self) -> usize;
    /// Copies the frame's bytes into `out` (exactly `out.len()` of them, no allocation).
    fn read_into(&self, out: &mut [u8]) -> bool;
}

impl Payload for ZBytes {
    fn size(&self) -> usize {
        ZBytes::len(self)
    }
    fn read_into(&self, out: &mut [u8]) -> bool {
        use std::io::Read;
        ZBytes::len(self) == out.len() && self.reader().read_exact(out).is_ok()
    }
}

/// One frame from a peer: which inbound route it came by, its bytes, what came with them.
pub struct Inbound<P> {
    pub route: usize,
    pub payload: P,
    pub meta: Meta,
}

/// A route of frames over the link: one topic to or from one peer.
#[derive(Debug, Clone)]
pub struct Route {
    pub topic: Topic,
    /// The host whose key the frames travel under (this host for an outbound route).
    pub host: String,
}

/// Frames refused by the link before they reached the gateway: another layout, an attachment
/// that is not a [`Meta`], a full queue. Shared with the link's receiving threads.
#[derive(Debug, Default)]
pub struct LinkCounters {
    pub other_layout: AtomicU64,
    pub malformed: AtomicU64,
    pub queue_full: AtomicU64,
}

/// The network side of a gateway.
pub trait Link {
    type Payload: Payload;

    /// Sends one frame on outbound route `route` (an index into the routes it was opened with).
    fn send(&self, route: usize, bytes: &[u8], meta: Meta) -> Result<(), String>;

    /// One clock exchange with peer `host`: `None` if no answer came within `timeout`.
    fn ask_clock(&self, host: &str, timeout: Duration) -> Option<ClockSample>;

    /// Frames sent with a fresh allocation, the link's own buffers all in use.
    fn pool_exhausted(&self) -> u64;
}

/// Zenoh settings of a gateway: where it listens, whom it connects to, and how they prove who
/// they are.
pub struct ZenohSettings {
    pub listen: String,
    pub connect: Vec<String>,
    /// TLS with mutual authentication: the CA, this host's certificate and key, all PEM files.
    pub tls: Option<Tls>,
    /// Zenoh's access control, as JSON (`access_control`), where the link is authenticated.
    pub access_control: Option<serde_json::Value>,
}

pub struct Tls {
    pub ca: String,
    pub certificate: String,
    pub private_key: String,
}

impl ZenohSettings {
    /// The Zenoh configuration: a peer on the given endpoints only (no scouting, no gossip:
    /// nothing is sent to an address the deployment does not name), connections retried
    /// every 100 ms to 1 s, and a link lease of 2 s.
    pub fn config(&self) -> Result<zenoh::Config, String> {
        let scheme = if self.tls.is_some() { "tls" } else { "tcp" };
        let mut link = serde_json::json!({
            "tx": { "lease": 2000, "keep_alive": 4 },
        });
        if let Some(t) = &self.tls {
            link["tls"] = serde_json::json!({
                "root_ca_certificate": t.ca,
                "listen_certificate": t.certificate,
                "listen_private_key": t.private_key,
                "connect_certificate": t.certificate,
                "connect_private_key": t.private_key,
                "enable_mtls": true,
                "verify_name_on_connect": true,
            });
        }
        let mut config = serde_json::json!({
            "mode": "peer",
            "listen": { "endpoints": [format!("{scheme}/{}", self.listen)] },
            "connect": {
                "endpoints": self.connect.iter().map(|c| format!("{scheme}/{c}")).collect::<Vec<_>>(),
                "retry": { "period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2.0 },
            },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            "transport": {
                "link": link,
                "shared_memory": { "enabled": false },
            },
            "adminspace": { "enabled": false },
        });
        if let Some(acl) = &self.access_control {
            config["access_control"] = acl.clone();
        }
        zenoh::Config::from_json5(&config.to_string()).map_err(|e| e.to_string())
    }
}

/// A buffer the gateway owns and lends Zenoh, of one frame's size: written while no one else
/// holds it, shared (a reference count, no copy) while Zenoh sends it.
#[derive(Debug)]
struct Lent {
    bytes: Vec<u8>,
}

impl ZSliceBuffer for Lent {
    fn as_slice(&self) -> &[u8] {
        &self.bytes
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// The buffers of one outbound route, made at start: a frame is copied into one that Zenoh has
/// let go of (its reference is ours alone again), so that sending allocates nothing of the
/// gateway's own. All in use (Zenoh holding more frames than the pool): a fresh copy, counted.
#[derive(Debug)]
pub struct SendPool {
    buffers: Vec<Arc<Lent>>,
    pub exhausted: u64,
}

impl SendPool {
    pub fn new(count: usize, frame_bytes: usize) -> SendPool {
        SendPool {
            buffers: (0..count)
                .map(|_| {
                    Arc::new(Lent {
                        bytes: vec![0; frame_bytes],
                    })
                })
                .collect(),
            exhausted: 0,
        }
    }

    /// `bytes` in a buffer of the pool, as Zenoh takes it.
    pub fn lend(&mut self, bytes: &[u8]) -> ZBytes {
        for b in &mut self.buffers {
            if let Some(free) = Arc::get_mut(b)
                && free.bytes.len() == bytes.len()
            {
                free.bytes.copy_from_slice(bytes);
                return ZBytes::from(ZBuf::from(b.clone()));
            }
        }
        self.exhausted += 1;
        ZBytes::from(bytes.to_vec())
    }
}

/// Buffers per outbound route: frames Zenoh may hold at once before the pool runs out.
const LENT_PER_ROUTE: usize = 8;

/// The bytes of `topic`'s frames.
fn frame_bytes(topic: Topic) -> usize {
    let frame = pp_runtime::contract::frame_of(topic);
    shared_types::layout::all_frame_layouts()
        .into_iter()
        .find(|l| l.frame == frame)
        .map(|l| l.size)
        .expect("every topic's frame has a layout")
}

/// The gateway's Zenoh session with its publishers, subscribers and clock queryable.
pub struct ZenohLink {
    session: zenoh::Session,
    keys: KeyNames,
    /// The peers' clock answers, `[t1 echoed, t2, t3]`: one channel for all requests, so that
    /// an answer after its request's deadline lands in it (and is recognised as late by its
    /// `t1`) instead of in a channel already dropped.
    clock_answers: (Sender<[u64; 3]>, crossbeam_channel::Receiver<[u64; 3]>),
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    /// Per outbound route: the frames' buffers and the attachments'. Locked by the sending
    /// thread only (uncontended).
    lent: std::sync::Mutex<Vec<(SendPool, SendPool)>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _clock: zenoh::query::Queryable<()>,
}

impl ZenohLink {
    /// Opens the session, a publisher for each of `outbound`, a subscriber for each of
    /// `inbound` (its frames to `sink`, by index in `inbound`), and the clock queryable.
    pub fn open(
        settings: &ZenohSettings,
        keys: KeyNames,
        local_host: &str,
        outbound: &[Route],
        inbound: &[Route],
        sink: Sender<Inbound<ZBytes>>,
        counters: Arc<LinkCounters>,
    ) -> Result<ZenohLink, String> {
        let session = zenoh::open(settings.config()?)
            .wait()
            .map_err(|e| format!("zenoh session: {e}"))?;
        let mut publishers = Vec::new();
        for r in outbound {
            let key = keys.frames(&r.host, r.topic, layout_of(r.topic));
            let p = session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Drop)
                .priority(priority(r.topic))
                // Out at once, not batched with what follows: a frame a cycle waits for.
                .express(r.topic != Topic::Stereo && r.topic != Topic::SimStereo)
                .wait()
                .map_err(|e| format!("publisher {key}: {e}"))?;
            publishers.push(p);
        }
        let mut subscribers = Vec::new();
        for (route, r) in inbound.iter().enumerate() {
            let key = keys.frames_any_layout(&r.host, r.topic);
            let own = format!("{:016x}", layout_of(r.topic));
            let (sink, counters) = (sink.clone(), counters.clone());
            let (topic, host) = (r.topic, r.host.clone());
            let warned = std::sync::atomic::AtomicBool::new(false);
            let s = session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let layout = sample.key_expr().as_str().rsplit('/').next().unwrap_or("");
                    if layout != own {
                        counters.other_layout.fetch_add(1, Ordering::Relaxed);
                        if !warned.swap(true, Ordering::Relaxed) {
                            tracing::error!(
                                topic = topic.as_str(),
                                peer = %host,
                                peer_layout = layout,
                                layout = %own,
                                "a peer sends frames of another layout: refused, not decoded \
                                 (the two hosts run different builds of the wire contract)"
                            );
                        }
                        return;
                    }
                    let Some(meta) = sample
                        .attachment()
                        .and_then(|a| Meta::from_bytes(&a.to_bytes()))
                    else {
                        counters.malformed.fetch_add(1, Ordering::Relaxed);
                        return;
                    };
                    let frame = Inbound {
                        route,
                        payload: sample.payload().clone(),
                        meta,
                    };
                    if sink.try_send(frame).is_err() {
                        counters.queue_full.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(|e| format!("subscriber {key}: {e}"))?;
            subscribers.push(s);
        }
        let clock_key = keys.clock(local_host);
        let clock = session
            .declare_queryable(clock_key.clone())
            .callback(|query| {
                let t2 = pp_runtime::monotonic_ns();
                let Some(t1) = query
                    .payload()
                    .map(|p| p.to_bytes())
                    .filter(|b| b.len() == 8)
                else {
                    return;
                };
                let mut answer = [0u8; 24];
                answer[..8].copy_from_slice(&t1);
                answer[8..16].copy_from_slice(&t2.to_le_bytes());
                let t3 = pp_runtime::monotonic_ns();
                answer[16..].copy_from_slice(&t3.to_le_bytes());
                let _ = query
                    .reply(query.key_expr().clone(), answer.to_vec())
                    .wait();
            })
            .wait()
            .map_err(|e| format!("queryable {clock_key}: {e}"))?;
        let lent = outbound
            .iter()
            .map(|r| {
                let count = if frame_bytes(r.topic) > 1 << 20 {
                    2
                } else {
                    LENT_PER_ROUTE
                };
                (
                    SendPool::new(count, frame_bytes(r.topic)),
                    SendPool::new(LENT_PER_ROUTE, Meta::BYTES),
                )
            })
            .collect();
        Ok(ZenohLink {
            session,
            keys,
            clock_answers: crossbeam_channel::bounded(16),
            publishers,
            lent: std::sync::Mutex::new(lent),
            _subscribers: subscribers,
            _clock: clock,
        })
    }
}

fn priority(topic: Topic) -> Priority {
    match topic {
        Topic::Stereo | Topic::SimStereo => Priority::DataHigh,
        _ => Priority::RealTime,
    }
}

impl Link for ZenohLink {
    type Payload = ZBytes;

    fn send(&self, route: usize, bytes: &[u8], meta: Meta) -> Result<(), String> {
        let (payload, attachment) = {
            let mut lent = self.lent.lock().map_err(|_| "a poisoned pool".to_owned())?;
            let (frames, metas) = &mut lent[route];
            (frames.lend(bytes), metas.lend(&meta.to_bytes()))
        };
        self.publishers[route]
            .put(payload)
            .attachment(attachment)
            .wait()
            .map_err(|e| e.to_string())
    }

    fn pool_exhausted(&self) -> u64 {
        self.lent
            .lock()
            .map(|l| l.iter().map(|(a, b)| a.exhausted + b.exhausted).sum())
            .unwrap_or(0)
    }

    fn ask_clock(&self, host: &str, timeout: Duration) -> Option<ClockSample> {
        let (answers_in, answers) = &self.clock_answers;
        while answers.try_recv().is_ok() {}
        let t1 = pp_runtime::monotonic_ns();
        let sink = answers_in.clone();
        self.session
            .get(self.keys.clock(host))
            .payload(t1.to_le_bytes().to_vec())
            .timeout(timeout)
            .callback(move |reply| {
                let Ok(sample) = reply.result() else {
                    return;
                };
                let b = sample.payload().to_bytes();
                if b.len() == 24 {
                    let word =
                        |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
                    let _ = sink.try_send([word(0), word(8), word(16)]);
                }
            })
            .wait()
            .ok()?;
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let [echo, t2, t3] = answers.recv_deadline(deadline).ok()?;
            if echo == t1 {
                let t4 = pp_runtime::monotonic_ns();
                return Some(ClockSample { t1, t2, t3, t4 });
            }
        }
    }
}

/// Zenoh's access control for this host, derived from the cell: each peer, known by its
/// certificate's common name (its host name), may publish its own topics that this host reads,
/// subscribe to this host's topics that it reads, and ask for this host's clock; this host
/// sends it only the same. Everything else is denied.
pub fn access_control(
    keys: &KeyNames,
    topology: &pp_runtime::hosts::Topology,
) -> serde_json::Value {
    use pp_runtime::hosts::Direction;
    use serde_json::json;
    let local = &topology.local().name;
    let crossings = topology.crossings();
    let (mut rules, mut subjects, mut policies) = (Vec::new(), Vec::new(), Vec::new());
    for p in topology.peers() {
        let peer = &topology.hosts[p].name;
        let topics = |d: Direction| -> Vec<String> {
            crossings
                .iter()
                .filter(|c| c.peer == p && c.direction == d)
                .map(|c| {
                    let host = if d == Direction::Out { local } else { peer };
                    keys.frames_any_layout(host, c.topic)
                })
                .collect()
        };
        let (ins, outs) = (topics(Direction::In), topics(Direction::Out));
        let mut ids = Vec::new();
        let mut rule = |name: &str, messages: &[&str], flow: &str, key_exprs: Vec<String>| {
            if key_exprs.is_empty() {
                return;
            }
            let id = format!("{peer}-{name}");
            rules.push(json!({
                "id": id, "messages": messages, "flows": [flow],
                "permission": "allow", "key_exprs": key_exprs,
            }));
            ids.push(id);
        };
        rule("publishes", &["put"], "ingress", ins.clone());
        rule("reads", &["declare_subscriber"], "ingress", outs.clone());
        rule("asks-clock", &["query"], "ingress", vec![keys.clock(local)]);
        rule(
            "answers-clock",
            &["declare_queryable", "reply"],
            "ingress",
            vec![keys.clock(peer)],
        );
        rule("sent", &["put"], "egress", outs);
        rule("read", &["declare_subscriber"], "egress", ins);
        rule("asked-clock", &["query"], "egress", vec![keys.clock(peer)]);
        rule(
            "answered-clock",
            &["declare_queryable", "reply"],
            "egress",
            vec![keys.clock(local)],
        );
        subjects.push(json!({ "id": peer, "cert_common_names": [peer] }));
        policies.push(json!({ "rules": ids, "subjects": [peer] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lent_buffer_comes_back_once_zenoh_lets_go() {
        let mut pool = SendPool::new(2, 4);
        let a = pool.lend(&[1, 2, 3, 4]);
        let b = pool.lend(&[5, 6, 7, 8]);
        assert_eq!(a.to_bytes().as_ref(), &[1, 2, 3, 4]);
        assert_eq!(
            b.to_bytes().as_ref(),
            &[5, 6, 7, 8],
            "the other buffer, not the first"
        );
        // Both held: a third frame is a fresh copy, counted.
        let c = pool.lend(&[9, 9, 9, 9]);
        assert_eq!(
            (c.to_bytes().as_ref(), pool.exhausted),
            (&[9u8, 9, 9, 9][..], 1)
        );
        drop(a);
        let d = pool.lend(&[0, 0, 0, 1]);
        assert_eq!(d.to_bytes().as_ref(), &[0, 0, 0, 1]);
        assert_eq!(pool.exhausted, 1, "the first buffer, free again");
        assert_eq!(
            b.to_bytes().as_ref(),
            &[5, 6, 7, 8],
            "a held buffer is never written"
        );
    }
}
