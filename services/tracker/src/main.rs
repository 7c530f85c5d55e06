//! `pp-tracker`: StereoFrame + RobotState -> KeypointFrame.

use pp_runtime::{Result, RuntimeError, ServiceSection, exit_on_error, run_loop};
use pp_tracker::{TrackerConfig, build_keypoints};
use shared_types::{
    KeypointFrame, NO_CYCLE, RobotState, ServiceCounters, ServiceId, ServiceState, StereoFrame,
};

fn main() {
    exit_on_error(ServiceId::Tracker, run);
}

fn run() -> Result<()> {
    let (ctx, cfg) = pp_runtime::start::<TrackerConfig>(ServiceId::Tracker)?;
    let stereo = ctx.ipc.subscriber::<StereoFrame>()?;
    let robot = ctx.ipc.subscriber::<RobotState>()?;
    let out = ctx.ipc.publisher::<KeypointFrame>()?;
    let mut beat = ctx.heartbeat()?;
    let waitset = ctx.ipc.waitset()?;
    let on_stereo = waitset
        .attach_notification(stereo.listener())
        .map_err(|e| RuntimeError::ipc("attach stereo", e))?;
    let on_robot = waitset
        .attach_notification(robot.listener())
        .map_err(|e| RuntimeError::ipc("attach robot", e))?;
    let beat_tick = waitset
        .attach_interval(ctx.deployment.heartbeat_period())
        .map_err(|e| RuntimeError::ipc("heartbeat interval", e))?;
    ctx.ready(cfg.realtime(), &beat);

    let mut latest_robot: Option<RobotState> = None;
    let mut counters = ServiceCounters::default();
    let mut last_cycle = NO_CYCLE;
    run_loop(&waitset, |id| {
        if id.has_event_from(&on_robot) {
            if let Some(r) = robot.latest()? {
                latest_robot = Some(r);
            }
        }
        if id.has_event_from(&on_stereo) {
            // The robot state may have arrived in the same wake-up: read it first.
            if let Some(r) = robot.latest()? {
                latest_robot = Some(r);
            }
            let mut failure = None;
            stereo.drain(|frame| {
                let Some(r) = latest_robot.as_ref() else {
                    counters.rejected += 1; // no robot state yet: robot points unknown
                    return;
                };
                let sent = out.publish_in_place(|kp| {
                    build_keypoints(frame, r, kp);
                    true
                });
                match sent {
                    Ok(_) => {
                        counters.handled += 1;
                        if frame.header.cycle_id != NO_CYCLE {
                            last_cycle = frame.header.cycle_id;
                        }
                    }
                    Err(e) => failure = Some(e),
                }
            })?;
            if let Some(e) = failure {
                return Err(e);
            }
        }
        if id.has_event_from(&beat_tick) {
            let state = if latest_robot.is_some() {
                ServiceState::Running
            } else {
                ServiceState::Degraded
            };
            beat.send(state, last_cycle, &counters, 0)?;
        }
        Ok(())
    })?;
    beat.stopping();
    Ok(())
}
