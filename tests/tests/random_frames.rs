//! Each service process, alone, under frames of random bytes (and genuine frames with words
//! set to NaN, infinities, the ends of the integers: `pp_system_tests::fuzz::mutate_frame`) on
//! every topic it reads, as a faulty or hostile process of the services' user would write
//! them: it keeps running and heartbeating, counts what it refused, and stops cleanly on
//! SIGTERM. The control side's consumers, with their invariants, are fuzzed at 10^6 inputs in
//! `fuzz_frames.rs`; this is the same on the real binaries, through shared memory.

mod common;

use std::time::{Duration, Instant};

use common::{Service, heartbeat};
use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use pp_runtime::monotonic_ns;
use pp_runtime::testing::TestDeployment;
use pp_system_tests::fuzz::{XorShift, frame_bytes, mutate_frame};
use shared_types::{
    ActionFrame, Frame, Heartbeat, KeypointFrame, RobotState, SafetyVerdict, ServiceId,
    ServiceState, StereoFrame, TargetCommand,
};

/// How long each service is fed.
const FEED: Duration = Duration::from_millis(1500);

/// A topic the rogue writes: random or mutated frames of `T`, stamped near now.
struct Feed<T: Frame + Copy> {
    out: FramePublisher<T>,
}

impl<T: Frame + Copy> Feed<T> {
    fn open(ipc: &Ipc) -> Feed<T> {
        Feed {
            out: ipc
                .publisher()
                .expect("the topic's publisher slot (its owner is not running)"),
        }
    }

    /// One frame: a plausible one (its 8-byte words that look like stamps set to now) then
    /// mutated.
    fn send(&self, rng: &mut XorShift) {
        // SAFETY: plain data, every bit pattern (zeroes too) a value.
        let mut f: T = unsafe { std::mem::zeroed() };
        let now = monotonic_ns();
        for w in frame_bytes(&mut f).chunks_mut(8) {
            if w.len() == 8 && rng.below(3) == 0 {
                w.copy_from_slice(&(now - rng.below(50) as u64 * 1_000_000).to_le_bytes());
            }
        }
        mutate_frame(&mut f, rng);
        self.out.publish(&f).expect("publish");
    }
}

/// Stereo frames in place (1.8 MB: never on the stack): a random header, random pixels.
fn send_stereo(out: &FramePublisher<StereoFrame>, rng: &mut XorShift) {
    out.publish_in_place(|f| {
        mutate_frame(&mut f.header, rng);
        f.header.stamps.t_capture_ns = [monotonic_ns(); 2];
        for view in f.images.iter_mut() {
            let seed = rng.next();
            for (i, chunk) in view.chunks_mut(8).enumerate() {
                let v = (seed ^ i as u64)
                    .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                    .to_le_bytes();
                chunk.copy_from_slice(&v[..chunk.len()]);
            }
        }
        true
    })
    .expect("publish");
}

/// Something the rogue sends one frame of at a time.
trait Sends {
    fn send(&self, rng: &mut XorShift);
}

impl<T: Frame + Copy> Sends for Feed<T> {
    fn send(&self, rng: &mut XorShift) {
        Feed::send(self, rng)
    }
}

impl Sends for FramePublisher<StereoFrame> {
    fn send(&self, rng: &mut XorShift) {
        send_stereo(self, rng)
    }
}

fn feed_of(ipc: &Ipc, topic: &str) -> Box<dyn Sends> {
    match topic {
        "stereo" => Box::new(ipc.publisher::<StereoFrame>().unwrap()),
        "robot" => Box::new(Feed::<RobotState>::open(ipc)),
        "keypoints" => Box::new(Feed::<KeypointFrame>::open(ipc)),
        "action" => Box::new(Feed::<ActionFrame>::open(ipc)),
        "target" => Box::new(Feed::<TargetCommand>::open(ipc)),
        "verdict" => Box::new(Feed::<SafetyVerdict>::open(ipc)),
        "heartbeat" => Box::new(Feed::<Heartbeat>::open(ipc)),
        other => panic!("no topic {other}"),
    }
}

/// Feeds `service` on `topics` for FEED; returns its heartbeat before and after.
fn feed(service: &str, config_tail: &str, topics: &[&str]) -> (Heartbeat, Heartbeat) {
    let t = TestDeployment::new("rand");
    let config = t.write_config(config_tail);
    let id = ServiceId::from_name(service).unwrap();
    let (before, after);
    {
        let ipc = Ipc::open(&t.deployment(), "rogue").unwrap();
        let beats: FrameSubscriber<Heartbeat> = ipc.subscriber().unwrap();
        let mut svc = Service::start(service, &config);
        before = heartbeat(&beats, id);
        let feeds: Vec<(&str, Box<dyn Sends>)> =
            topics.iter().map(|t| (*t, feed_of(&ipc, t))).collect();
        let mut rng = XorShift(0x5eed_0000_0000_0007 ^ id as u64);
        let end = Instant::now() + FEED;
        let mut round = 0u64;
        while Instant::now() < end {
            round += 1;
            for (topic, f) in &feeds {
                // Stereo frames at about 30 Hz: 1.8 MB each.
                if *topic != "stereo" || round % 16 == 0 {
                    f.send(&mut rng);
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        after = heartbeat(&beats, id);
        assert!(
            svc.0.try_wait().unwrap().is_none(),
            "{service} ended under random frames"
        );
        assert_ne!(
            after.state,
            ServiceState::Faulted as u32,
            "{service}: {after:?}"
        );
        svc.stop();
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
    (before, after)
}

fn refused(before: &Heartbeat, after: &Heartbeat) -> u64 {
    after.counters.rejected - before.counters.rejected
}

#[test]
fn the_bridge_refuses_and_counts_random_commands_and_verdicts() {
    let (b, a) = feed(
        "franka-bridge",
        "[franka-bridge]\nbackend = \"loopback\"\n",
        &["target", "verdict"],
    );
    assert!(refused(&b, &a) > 500, "{b:?}\n{a:?}");
    assert_eq!(
        a.counters.handled, 0,
        "a random command was followed: {a:?}"
    );
}

#[test]
fn the_controller_refuses_and_counts_random_actions_states_and_verdicts() {
    let (b, a) = feed("controller", "", &["action", "robot", "verdict"]);
    assert!(refused(&b, &a) > 500, "{b:?}\n{a:?}");
}

#[test]
fn the_watchdog_refuses_random_heartbeats_and_judges_random_frames() {
    let (b, a) = feed(
        "watchdog",
        "[watchdog]\nservices = [\"camera\", \"tracker\", \"policy\", \"controller\", \"franka-bridge\"]\n",
        &["heartbeat", "keypoints", "target", "robot"],
    );
    assert!(refused(&b, &a) > 100, "{b:?}\n{a:?}");
}

#[test]
fn the_tracker_survives_random_stereo_frames_and_robot_states() {
    let (b, a) = feed(
        "tracker",
        "[tracker]\nobject_points = 0\n",
        &["stereo", "robot"],
    );
    assert!(
        a.counters.handled + a.counters.rejected > b.counters.handled + b.counters.rejected,
        "no frame reached it: {b:?}\n{a:?}"
    );
}

#[test]
fn the_policy_survives_random_keypoint_frames() {
    let (b, a) = feed(
        "policy",
        "[policy]\nbackend = \"scripted\"\n[policy.scripted]\ncenter_m = [0.45, 0.0, 0.35]\nradius_m = 0.05\nperiod_cycles = 60\n",
        &["keypoints"],
    );
    assert!(
        a.counters.handled + a.counters.rejected > b.counters.handled + b.counters.rejected + 100,
        "{b:?}\n{a:?}"
    );
}

#[test]
fn the_recorder_records_random_frames_of_every_topic_and_reads_them_back() {
    let dir = std::env::temp_dir().join(format!("pp-random-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    feed(
        "recorder",
        &format!("[recorder]\nfolder = \"{}\"\n", dir.display()),
        &[
            "stereo",
            "robot",
            "keypoints",
            "action",
            "target",
            "verdict",
            "heartbeat",
        ],
    );
    let file = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a recording");
    let run = pp_recorder::replay::RecordedRun::read(&file).expect("it reads back");
    assert!(!run.robot.is_empty(), "no robot state recorded");
    let _ = std::fs::remove_dir_all(&dir);
}
