//! `serve` runs a task as a service: its sources wake it, its health goes out as heartbeats (at
//! once when it asks), `Next::Done` ends the loop, and the last heartbeat carries the final
//! counters after `finish`.

use std::time::{Duration, Instant};

use pp_runtime::ipc::{FramePublisher, FrameSubscriber, Ipc};
use pp_runtime::realtime::RealtimeConfig;
use pp_runtime::testing::TestDeployment;
use pp_runtime::{
    Beats, Health, Next, ServiceContext, StopReason, Task, Wakes, Woke, process_epoch, serve,
};
use shared_types::{
    Heartbeat, KeypointFrame, NO_CYCLE, SafetyVerdict, ServiceCounters, ServiceId, ServiceState,
};

struct Inputs {
    keypoints: FrameSubscriber<KeypointFrame>,
}

#[derive(Clone, Copy, PartialEq)]
enum Wake {
    Keypoints,
    Tick,
}

/// Counts cycle frames; faults at cycle 2 (a heartbeat now), is done at cycle 3.
struct Counting {
    /// Says "up" once, at its first tick, so that the test publishes only to a listening task.
    up: FramePublisher<SafetyVerdict>,
    said_up: bool,
    counters: ServiceCounters,
    last_cycle: u64,
    fault: u32,
    finished: bool,
}

impl Task for Counting {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.keypoints, Wake::Keypoints);
        wakes.every(Duration::from_millis(10), "tick", Wake::Tick);
    }

    fn on_wake(
        &mut self,
        inputs: &Inputs,
        woke: Woke<Wake>,
        _: &mut Beats,
    ) -> pp_runtime::Result<Next> {
        match woke {
            Woke::Task(Wake::Tick) if !self.said_up => {
                self.up.publish(&SafetyVerdict {
                    seq: 1,
                    epoch: process_epoch(),
                    t_ns: pp_runtime::monotonic_ns(),
                    cycle_id: NO_CYCLE,
                    state: 0,
                    reason: 0,
                    source: 0,
                    _reserved: 0,
                    mac: [0; 16],
                })?;
                self.said_up = true;
            }
            Woke::Task(Wake::Keypoints) => {
                let mut faulted = false;
                inputs.keypoints.drain(|kp| {
                    self.counters.handled += 1;
                    self.last_cycle = kp.cycle_id;
                    if kp.cycle_id == 2 {
                        self.fault = 9;
                        faulted = true;
                    }
                })?;
                if self.last_cycle == 3 {
                    return Ok(Next::Done);
                }
                if faulted {
                    return Ok(Next::BeatNow);
                }
            }
            _ => {}
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        Health {
            fault: self.fault,
            ..Health::of(ServiceState::Running, self.last_cycle, self.counters)
        }
    }

    fn finish(&mut self, _inputs: &Inputs, reason: StopReason) -> pp_runtime::Result<()> {
        assert_eq!(reason, StopReason::Requested);
        self.finished = true;
        // Counted after the loop: the last heartbeat must carry it.
        self.counters.clamped += 1;
        Ok(())
    }
}

/// The served side's context: its own node of the test deployment.
fn context(deployment: pp_runtime::config::Deployment, id: ServiceId) -> ServiceContext {
    ServiceContext {
        id,
        epoch: process_epoch(),
        config: deployment.config_path.clone(),
        ipc: Ipc::open(&deployment, "served").unwrap(),
        deployment,
    }
}

fn wait_for<T: shared_types::PlainData + Copy>(
    sub: &FrameSubscriber<T>,
    within: Duration,
    mut until: impl FnMut(&T) -> bool,
) -> Option<T> {
    let end = Instant::now() + within;
    while Instant::now() < end {
        let mut found = None;
        sub.drain(|f| {
            if found.is_none() && until(f) {
                found = Some(*f);
            }
        })
        .unwrap();
        if found.is_some() {
            return found;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    None
}

#[test]
fn a_served_task_is_woken_beats_at_once_when_asked_and_ends_with_its_final_counters() {
    let t = TestDeployment::new("task");
    let mut deployment = t.deployment();
    // A heartbeat every 5 s: one within the test's 1 s windows came because the task asked.
    deployment.heartbeat_hz = 0.2;
    let test = Ipc::open(&deployment, "test").unwrap();
    let heartbeats = test.subscriber::<Heartbeat>().unwrap();
    let up = test.subscriber::<SafetyVerdict>().unwrap();
    let keypoints = test.publisher::<KeypointFrame>().unwrap();

    let served = {
        let deployment = deployment.clone();
        std::thread::spawn(move || {
            let ctx = context(deployment, ServiceId::Policy);
            let inputs = Inputs {
                keypoints: ctx.ipc.subscriber().unwrap(),
            };
            let mut task = Counting {
                up: ctx.ipc.publisher().unwrap(),
                said_up: false,
                counters: ServiceCounters::default(),
                last_cycle: NO_CYCLE,
                fault: 0,
                finished: false,
            };
            let reason = serve(&ctx, &RealtimeConfig::default(), &inputs, &mut task).unwrap();
            (reason, task.finished)
        })
    };
    assert!(
        wait_for(&up, Duration::from_secs(10), |_| true).is_some(),
        "the task's tick never woke it"
    );
    let publish = |cycle_id| {
        keypoints
            .publish_in_place(|kp| {
                kp.cycle_id = cycle_id;
                true
            })
            .unwrap();
    };
    publish(1);
    publish(2);
    let fault = wait_for(&heartbeats, Duration::from_secs(1), |h| h.fault != 0)
        .expect("the fault's heartbeat came at once, not at the next tick");
    assert_eq!((fault.fault, fault.last_cycle_id), (9, 2));
    assert_eq!(fault.counters.handled, 2);

    publish(3);
    let last = wait_for(&heartbeats, Duration::from_secs(2), |h| {
        h.state == ServiceState::Stopping as u32
    })
    .expect("a Stopping heartbeat once the task is done");
    assert_eq!(last.last_cycle_id, 3);
    assert_eq!(
        (last.counters.handled, last.counters.clamped),
        (3, 1),
        "the last heartbeat carries what finish counted"
    );
    let (reason, finished) = served.join().unwrap();
    assert_eq!(reason, StopReason::Requested);
    assert!(finished);
}

/// Handles each frame slowly (100 ms), beating between them.
struct Slow {
    counters: ServiceCounters,
}

impl Task for Slow {
    type Inputs = Inputs;
    type Wake = Wake;

    fn wakes<'i>(&self, inputs: &'i Inputs, wakes: &mut Wakes<'i, Wake>) {
        wakes.frames(&inputs.keypoints, Wake::Keypoints);
    }

    fn on_wake(
        &mut self,
        inputs: &Inputs,
        woke: Woke<Wake>,
        beats: &mut Beats,
    ) -> pp_runtime::Result<Next> {
        if woke.is(Wake::Keypoints) {
            let mut last = NO_CYCLE;
            inputs.keypoints.try_drain(|kp| {
                std::thread::sleep(Duration::from_millis(100));
                self.counters.handled += 1;
                last = kp.cycle_id;
                beats.between_inputs(self.health())
            })?;
            if last == 3 {
                return Ok(Next::Done);
            }
        }
        Ok(Next::Wait)
    }

    fn health(&self) -> Health {
        Health::of(ServiceState::Running, NO_CYCLE, self.counters)
    }
}

#[test]
fn a_task_working_through_a_backlog_beats_between_its_inputs() {
    let t = TestDeployment::new("backlog");
    let deployment = t.deployment(); // 50 Hz heartbeats: a 20 ms period, five per slow frame
    let test = Ipc::open(&deployment, "test").unwrap();
    let heartbeats = test.subscriber::<Heartbeat>().unwrap();
    let keypoints = test.publisher::<KeypointFrame>().unwrap();
    let served = std::thread::spawn(move || {
        let ctx = context(deployment, ServiceId::Tracker);
        let inputs = Inputs {
            keypoints: ctx.ipc.subscriber().unwrap(),
        };
        let mut task = Slow {
            counters: ServiceCounters::default(),
        };
        serve(&ctx, &RealtimeConfig::default(), &inputs, &mut task).unwrap()
    });
    // Its first heartbeat tick: the task is up and subscribed.
    assert!(wait_for(&heartbeats, Duration::from_secs(10), |_| true).is_some());
    // Three frames at once: one wake-up, 300 ms in the drain.
    for cycle_id in 1..=3 {
        keypoints
            .publish_in_place(|kp| {
                kp.cycle_id = cycle_id;
                true
            })
            .unwrap();
    }
    let mut handled_seen = Vec::new();
    wait_for(&heartbeats, Duration::from_secs(5), |h| {
        if h.state == ServiceState::Running as u32 {
            handled_seen.push(h.counters.handled);
        }
        h.state == ServiceState::Stopping as u32
    })
    .expect("a Stopping heartbeat once the backlog is done");
    assert_eq!(served.join().unwrap(), StopReason::Requested);
    for n in [1, 2] {
        assert!(
            handled_seen.contains(&n),
            "no heartbeat between the inputs after {n} handled: {handled_seen:?}"
        );
    }
}
