//! `pointpolicy reset`: the operator's end of a latched Stop (DESIGN 5). Shows what latched
//! it, and refuses unless the cell is in a state to resume from: the watchdog is up (a fresh
//! verdict), the bridge's newest `RobotState` is fresh, the arm is at rest, and the bridge is
//! in control of it (it can hold it: the `fci` backend's control ends at a Stop, and comes
//! back with a restart of the bridge). Then it writes a reset record of a later generation,
//! with who ran it by the kernel's account (real uid, login uid), into the latch and its
//! history. The services see it within a heartbeat period; the watchdog then holds until every
//! service is healthy, as at start-up.
//!
//! `pointpolicy init`: the installation's first record, "never latched"; without one, the
//! services start in Stop.

use std::time::{Duration, Instant};

use pp_runtime::config::Deployment;
use pp_runtime::ipc::Ipc;
use pp_runtime::latch::{Operator, StopLatch};
use pp_runtime::{Result, RuntimeError, monotonic_ns};
use shared_types::{RobotMode, RobotState, SafetyVerdict};

/// Joint speed above which the arm counts as moving, rad/s (a held arm shows sensor noise of
/// a few mrad/s).
const MOVING_RAD_S: f64 = 0.02;

/// A state or verdict older than this is no sign of a live service: the bridge publishes at
/// 100 Hz or more, the watchdog at 50 Hz or more.
const FRESH: Duration = Duration::from_millis(200);

/// How long the command listens for the bridge and the watchdog.
const LISTEN: Duration = Duration::from_millis(600);

/// Why the cell is not in a state to resume from, in one line; `None` where it is.
pub fn refusal(
    state: Option<&RobotState>,
    verdict: Option<&SafetyVerdict>,
    now_ns: u64,
) -> Option<String> {
    let age_ms = |t: u64| now_ns.saturating_sub(t) as f64 / 1e6;
    let fresh = |t: u64| t <= now_ns && now_ns - t <= FRESH.as_nanos() as u64;
    match verdict {
        None => return Some("no verdict from the watchdog: it is not running".into()),
        Some(v) if !fresh(v.t_ns) => {
            return Some(format!(
                "the watchdog's newest verdict is {:.0} ms old: it is not running",
                age_ms(v.t_ns)
            ));
        }
        Some(_) => {}
    }
    let Some(s) = state else {
        return Some("no robot state: the bridge is not running".into());
    };
    if !fresh(s.t_ns) {
        return Some(format!(
            "the bridge's newest robot state is {:.0} ms old: it is not running",
            age_ms(s.t_ns)
        ));
    }
    if is_moving(s) {
        return Some(format!(
            "the arm is moving (mode {}, fastest joint {:.3} rad/s): bring it to rest first",
            s.mode,
            fastest_joint(s)
        ));
    }
    if s.in_control == 0 {
        return Some(
            "the bridge no longer controls the arm (its control ended at the Stop): restart the bridge, then reset".into(),
        );
    }
    None
}

/// Resets the latch of `deployment` for `who`; nothing latched is no error.
pub fn reset(deployment: &Deployment, who: &Operator) -> Result<()> {
    let latch = StopLatch::of(deployment);
    let Some(cause) = latch.latched() else {
        println!("no Stop is latched in {}", latch.path().display());
        return Ok(());
    };
    println!(
        "latched Stop: {} (source {}, cycle {}, by {}, at unix {:.0})",
        cause.reason,
        cause.source.as_deref().unwrap_or("-"),
        cause.cycle_id,
        cause.by,
        cause.unix_s
    );
    let (state, verdict) = listen(deployment, LISTEN)?;
    if let Some(why) = refusal(state.as_ref(), verdict.as_ref(), monotonic_ns()) {
        return Err(RuntimeError::Service(format!("not reset: {why}")));
    }
    println!("the watchdog is up, the arm at rest and in the bridge's control");
    latch
        .reset(who)
        .map_err(|e| RuntimeError::failed(latch.path().display().to_string(), e))?;
    tracing::warn!(by = %who.name, uid = who.uid, reason = %cause.reason,
        "Stop latch reset by the operator");
    println!(
        "reset by {} (uid {}, login uid {}): the watchdog holds until every service is healthy, then runs",
        who.name,
        who.uid,
        who.login_uid
            .map(|u| u.to_string())
            .unwrap_or_else(|| "-".into())
    );
    Ok(())
}

/// Writes the installation's record where the deployment has none.
pub fn init(deployment: &Deployment) -> Result<()> {
    let latch = StopLatch::of(deployment);
    let by = format!("pointpolicy init ({})", operator().name);
    match latch.install(&by) {
        Ok(true) => println!("{}: never latched (installed)", latch.path().display()),
        Ok(false) => println!(
            "{}: a record exists already, kept{}",
            latch.path().display(),
            if latch.is_latched() {
                " (a Stop: `pointpolicy reset` ends it)"
            } else {
                ""
            }
        ),
        Err(e) => return Err(RuntimeError::failed(latch.path().display().to_string(), e)),
    }
    Ok(())
}

fn fastest_joint(s: &RobotState) -> f64 {
    s.dq_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

fn is_moving(s: &RobotState) -> bool {
    s.mode == RobotMode::Moving as u32 || fastest_joint(s) > MOVING_RAD_S
}

/// The newest RobotState and SafetyVerdict within `wait`.
fn listen(
    deployment: &Deployment,
    wait: Duration,
) -> Result<(Option<RobotState>, Option<SafetyVerdict>)> {
    let ipc = Ipc::open(deployment, &format!("reset-{}", std::process::id()))?;
    let states = ipc.subscriber::<RobotState>()?;
    let verdicts = ipc.subscriber::<SafetyVerdict>()?;
    let end = Instant::now() + wait;
    let (mut state, mut verdict) = (None, None);
    while Instant::now() < end {
        states.drain(|s| state = Some(*s))?;
        verdicts.drain(|v| verdict = Some(*v))?;
        let now = monotonic_ns();
        let fresh = |t: u64| t <= now && now - t <= FRESH.as_nanos() as u64 / 2;
        if state.is_some_and(|s| fresh(s.t_ns)) && verdict.is_some_and(|v| fresh(v.t_ns)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok((state, verdict))
}

/// Who runs the command, by the kernel's account: the real uid and the login uid (which
/// `sudo` keeps), named by the password database; never from the environment.
pub fn operator() -> Operator {
    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    let login_uid = std::fs::read_to_string("/proc/self/loginuid")
        .ok()
        .and_then(|s| s.trim().parse::<u32>().ok())
        // (uid_t)-1: no login session.
        .filter(|&u| u != u32::MAX);
    let name = user_name(login_uid.unwrap_or(uid)).unwrap_or_else(|| format!("uid {uid}"));
    Operator {
        name,
        uid,
        login_uid,
    }
}

/// The login name of `uid`, from the password database.
fn user_name(uid: u32) -> Option<String> {
    let mut buf = vec![0u8; 4096];
    let mut pwd: libc::passwd = unsafe { std::mem::zeroed() };
    let mut out: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: valid buffers of the stated sizes; `out` is set to `&pwd` or null.
    let rc =
        unsafe { libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr().cast(), buf.len(), &mut out) };
    if rc != 0 || out.is_null() {
        return None;
    }
    // SAFETY: pw_name points into `buf`, NUL-terminated, on success.
    let name = unsafe { std::ffi::CStr::from_ptr(pwd.pw_name) };
    Some(name.to_string_lossy().into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 100_000_000_000;

    fn state(mode: RobotMode, dq: f64) -> RobotState {
        RobotState {
            seq: 1,
            epoch: 1,
            t_ns: NOW - 5_000_000,
            ee_pose: shared_types::Pose::IDENTITY,
            q_rad: [0.0; 7],
            dq_rad_s: [0.0, dq, 0.0, 0.0, 0.0, 0.0, 0.0],
            gripper_width_m: 0.08,
            gripper_grasped: 0,
            mode: mode as u32,
            error_flags: 0,
            last_command_seq: 0,
            last_command_stamps: shared_types::CycleStamps::default(),
            target_pose: shared_types::Pose::IDENTITY,
            has_target: 0,
            in_control: 1,
        }
    }

    fn verdict(t_ns: u64) -> SafetyVerdict {
        SafetyVerdict {
            seq: 1,
            epoch: 1,
            t_ns,
            cycle_id: 0,
            state: shared_types::SafetyState::Stop as u32,
            reason: 0,
            source: 0,
            _reserved: 0,
            mac: [0; 16],
        }
    }

    #[test]
    fn an_arm_that_follows_a_target_or_whose_joints_turn_is_moving() {
        assert!(is_moving(&state(RobotMode::Moving, 0.0)));
        assert!(is_moving(&state(RobotMode::Stopped, -0.05)));
        assert!(!is_moving(&state(RobotMode::Stopped, 0.005)));
        assert!(!is_moving(&state(RobotMode::Holding, 0.0)));
    }

    #[test]
    fn a_reset_is_refused_for_a_stale_state_a_moving_arm_a_bridge_out_of_control_or_no_watchdog() {
        let at_rest = state(RobotMode::Stopped, 0.0);
        let live = verdict(NOW - 10_000_000);
        assert_eq!(refusal(Some(&at_rest), Some(&live), NOW), None);
        let why = |s: Option<&RobotState>, v: Option<&SafetyVerdict>| {
            refusal(s, v, NOW).expect("refused")
        };
        assert!(why(Some(&at_rest), None).contains("watchdog"));
        let old = verdict(NOW - 2_000_000_000);
        assert!(why(Some(&at_rest), Some(&old)).contains("watchdog"));
        let future = verdict(NOW + 2_000_000_000);
        assert!(why(Some(&at_rest), Some(&future)).contains("watchdog"));
        assert!(why(None, Some(&live)).contains("no robot state"));
        let stale = RobotState {
            t_ns: NOW - 1_000_000_000,
            ..at_rest
        };
        assert!(why(Some(&stale), Some(&live)).contains("1000 ms old"));
        let moving = state(RobotMode::Stopped, 0.1);
        assert!(why(Some(&moving), Some(&live)).contains("moving"));
        let uncontrolled = RobotState {
            in_control: 0,
            ..at_rest
        };
        assert!(why(Some(&uncontrolled), Some(&live)).contains("restart the bridge"));
    }

    #[test]
    fn the_operator_is_the_kernels_uid_not_the_environments_user() {
        // SAFETY: getuid has no preconditions.
        let uid = unsafe { libc::getuid() };
        // SAFETY: single-threaded at this point of the test; the variable is the test's own.
        unsafe { std::env::set_var("SUDO_USER", "mallory") };
        let who = operator();
        assert_eq!(who.uid, uid);
        assert_ne!(who.name, "mallory");
    }
}
