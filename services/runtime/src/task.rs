//! A service's loop, said once: what wakes it, what it does then, how it is. A service's `main`
//! builds its ports and its state and hands them to [`serve`], which owns the WaitSet, the
//! heartbeat and the life cycle (ready, the loop, the last heartbeat).
//!
//! The subscribers a task is woken by ([`Task::Inputs`]) live apart from the task itself: the
//! WaitSet borrows them for the whole loop while the task changes at every wake-up.
//!
//! ```text
//! struct Controller { .. }                     // the service's state and its publishers
//! struct Inputs { actions: FrameSubscriber<ActionFrame>, .. }
//! enum Wake { Action, Verdict }
//! impl Task for Controller { .. }
//! serve(&ctx, cfg.realtime(), &inputs, &mut controller)?;
//! ```

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use shared_types::{NO_CYCLE, PlainData, ServiceCounters, ServiceState};

use crate::error::{Result, RuntimeError};
use crate::heartbeat::HeartbeatSender;
use crate::ipc::{FrameSubscriber, IpcService, attach_tick};
use crate::realtime::RealtimeConfig;
use crate::service::{ServiceContext, StopReason, run_loop_until};

/// What a heartbeat says of a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Health {
    pub state: ServiceState,
    /// The cycle handled last ([`NO_CYCLE`] before the first).
    pub last_cycle: u64,
    pub counters: ServiceCounters,
    /// The service's fault code (0: none).
    pub fault: u32,
}

impl Health {
    /// No fault.
    pub fn of(state: ServiceState, last_cycle: u64, counters: ServiceCounters) -> Health {
        Health {
            state,
            last_cycle,
            counters,
            fault: 0,
        }
    }
}

impl Default for Health {
    fn default() -> Health {
        Health::of(ServiceState::Running, NO_CYCLE, ServiceCounters::default())
    }
}

/// What woke a task: one of its own sources, or the heartbeat tick (after which [`serve`] sends
/// the heartbeat).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woke<W> {
    Task(W),
    Heartbeat,
}

impl<W: PartialEq> Woke<W> {
    /// Whether this wake-up is `wake`.
    pub fn is(&self, wake: W) -> bool {
        *self == Woke::Task(wake)
    }
}

/// What a task asks for after a wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Wait for the next wake-up.
    Wait,
    /// A heartbeat now, not at the next tick: the watchdog must hear of a fault at once.
    BeatNow,
    /// The work is done (the last evaluation episode, the end of a recording): the loop ends
    /// as after SIGTERM, with [`StopReason::Requested`].
    Done,
}

/// The heartbeat, as a task sees it within a wake-up.
pub struct Beats<'a> {
    sender: &'a mut HeartbeatSender,
}

impl Beats<'_> {
    /// A heartbeat with `health` if a period has gone by since the last: a task working
    /// through a backlog of inputs (each `drain` callback) calls it between inputs, so that it
    /// does not look dead while it catches up (its inputs may keep coming faster than the
    /// backlog empties, and the wake-up never ends).
    pub fn between_inputs(&mut self, health: Health) -> Result<()> {
        if self.sender.due() {
            send(self.sender, &health)?;
        }
        Ok(())
    }
}

fn send(sender: &mut HeartbeatSender, h: &Health) -> Result<()> {
    sender.send(h.state, h.last_cycle, &h.counters, h.fault)
}

/// The sources that wake a task, each with the value [`Task::on_wake`] is given for it.
pub struct Wakes<'i, W> {
    sources: Vec<(Source<'i>, W)>,
}

enum Source<'i> {
    Frames(&'i Listener<IpcService>),
    Every(Duration, &'static str),
}

impl<'i, W> Wakes<'i, W> {
    /// Woken when a frame arrives on `input`.
    pub fn frames<T: PlainData>(&mut self, input: &'i FrameSubscriber<T>, wake: W) {
        self.sources.push((Source::Frames(input.listener()), wake));
    }

    /// Woken every `period` (a frame rate, a state rate); `what` names it in errors.
    pub fn every(&mut self, period: Duration, what: &'static str, wake: W) {
        self.sources.push((Source::Every(period, what), wake));
    }
}

/// A service's work between start-up and stop.
pub trait Task {
    /// The subscribers the task reads (woken by or not); the WaitSet borrows them.
    type Inputs;
    /// The names of the task's wake-up sources (an enum of its own).
    type Wake: Copy + PartialEq;

    /// Names what wakes the task: called once, before READY.
    fn wakes<'i>(&self, inputs: &'i Self::Inputs, wakes: &mut Wakes<'i, Self::Wake>);

    /// One source woke the WaitSet (the heartbeat tick included, before its heartbeat goes
    /// out). An error ends the service (exit 1).
    fn on_wake(
        &mut self,
        inputs: &Self::Inputs,
        woke: Woke<Self::Wake>,
        beats: &mut Beats<'_>,
    ) -> Result<Next>;

    /// What the heartbeat says now.
    fn health(&self) -> Health;

    /// After the loop, before the last heartbeat (whose counters it may still change): the
    /// frames still queued, a file to close, a backend to shut down.
    fn finish(&mut self, _inputs: &Self::Inputs, _reason: StopReason) -> Result<()> {
        Ok(())
    }
}

/// Runs `task` until SIGTERM / SIGINT, an error or [`Next::Done`]: attaches its sources and the
/// heartbeat tick, applies `realtime` and says READY, then calls [`Task::on_wake`] per wake-up
/// and sends a heartbeat at each tick, between the inputs of a wake-up when one is due
/// ([`Beats::between_inputs`]) and when the task asks ([`Next::BeatNow`]). Ends with [`Task::finish`] and the
/// `Stopping` heartbeat.
pub fn serve<T: Task>(
    ctx: &ServiceContext,
    realtime: &RealtimeConfig,
    inputs: &T::Inputs,
    task: &mut T,
) -> Result<StopReason> {
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    let mut wakes = Wakes {
        sources: Vec::new(),
    };
    task.wakes(inputs, &mut wakes);
    // Two lists: iceoryx2's interval guards borrow nothing ('static), its notification guards
    // borrow the inputs.
    let (mut on_frames, mut on_ticks) = (Vec::new(), Vec::new());
    for (source, wake) in wakes.sources {
        match source {
            Source::Frames(listener) => on_frames.push((
                waitset
                    .attach_notification(listener)
                    .map_err(|e| RuntimeError::ipc("attach an input", e))?,
                wake,
            )),
            Source::Every(period, what) => {
                on_ticks.push((attach_tick(&waitset, period, what)?, wake))
            }
        }
    }
    let beat_tick = attach_tick(&waitset, ctx.deployment.heartbeat_period(), "heartbeat")?;
    ctx.ready(realtime, &beat);

    let reason = run_loop_until(&waitset, |id| {
        let woke = if id.has_event_from(&beat_tick) {
            Woke::Heartbeat
        } else {
            let frames = on_frames.iter().find(|(g, _)| id.has_event_from(g));
            let woken = match frames {
                Some((_, wake)) => Some(wake),
                None => on_ticks
                    .iter()
                    .find(|(g, _)| id.has_event_from(g))
                    .map(|(_, wake)| wake),
            };
            match woken {
                Some(wake) => Woke::Task(*wake),
                None => return Ok(true),
            }
        };
        let next = task.on_wake(inputs, woke, &mut Beats { sender: &mut beat })?;
        // Not after every wake-up when one is due: the tick's own would follow within a period,
        // two where one does (a task with a backlog says so, `Beats::between_inputs`).
        if woke == Woke::Heartbeat || next == Next::BeatNow {
            send(&mut beat, &task.health())?;
        }
        Ok(next != Next::Done)
    })?;
    task.finish(inputs, reason)?;
    let h = task.health();
    beat.stopping(h.last_cycle, &h.counters);
    Ok(reason)
}
