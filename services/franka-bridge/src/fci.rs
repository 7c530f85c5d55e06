//! The `fci` backend: a Franka FR3 (FCI v10) or FER (FCI v5) through franka-rs, which runs the
//! 1 kHz loop on its own real-time thread with a jerk-limited online trajectory generator; the
//! bridge only moves its target (`CartesianTargetControl::set_target`) and reads its state.
//!
//! A loop that ends on its own (a reflex, a communication-constraint violation, a lost
//! connection, a deviation guard) is a fault: the error is kept, reported in `RobotState` and
//! the heartbeat, and nothing restarts motion but an explicit reset (a restart of the bridge).
//!
//! Hold brakes: the generator's target becomes where the arm is, and it decelerates on its
//! jerk-limited profile and comes back to that point. Stop brakes the same way and then ends
//! control on a thread of its own (franka-rs' `stop` settles and joins the loop, which takes
//! up to seconds), so that the service loop, its heartbeat and systemd's watchdog never wait
//! on it. At connect the robot's own protections are set: collision thresholds, the load, and
//! the deviation guard around the workspace.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use franka::{
    CartesianTargetControl, FrankaError, OtgLimits, RealtimeConfig, Robot, TargetControlOptions,
};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde::Deserialize;
use shared_types::robot_errors;

use crate::{Measured, Motion, RobotBackend};

/// Whether libfranka's real-time requirements are checked (`fci.realtime`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FciRealtime {
    #[default]
    Enforce,
    Ignore,
}

/// Who tracks the generator's pose (`fci.tracking`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Tracking {
    #[default]
    Robot,
    Impedance,
}

/// Why the arm or its hand could not be taken over.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error("cannot connect to {host}: {source}")]
    Robot { host: String, source: FrankaError },
    #[error("cannot start target control: {0}")]
    Control(FrankaError),
    #[error("cannot set the robot's protections (collision thresholds, load): {0}")]
    Protections(FrankaError),
    #[error("cannot connect to the hand at {host}: {source}")]
    Hand { host: String, source: FrankaError },
    #[error("hand state: {0}")]
    HandState(FrankaError),
    #[error("hand worker: {0}")]
    HandWorker(std::io::Error),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FciConfig {
    /// The robot's address, `host` or `host:port` (FCI command port 1337 by default).
    pub host: String,
    /// `enforce` (a PREEMPT_RT machine, as libfranka requires for a real arm) or `ignore`
    /// (franka-sim, or a first look on a desktop kernel).
    #[serde(default)]
    pub realtime: FciRealtime,
    /// The generator's translational budget: m/s, m/s^2, m/s^3 (franka-rs defaults; well inside
    /// the FR3's Cartesian limits of 3 m/s, 9 m/s^2, 4500 m/s^3).
    #[serde(default = "default_limits")]
    pub limits: [f64; 3],
    /// The rotational budget: rad/s, rad/s^2, rad/s^3.
    #[serde(default = "default_rotation_limits")]
    pub rotation_limits: [f64; 3],
    /// Who tracks the generator's pose: `robot` streams it to the arm's own Cartesian
    /// impedance controller (libfranka's pose interface); `impedance` sends franka-rs' own
    /// Cartesian impedance torques.
    #[serde(default)]
    pub tracking: Tracking,
    /// Loop thread `SCHED_FIFO` priority, 1..=`MAX_FIFO_PRIORITY` (the units'
    /// `LimitRTPRIO`; franka-rs' own default, 99, fails under them with `realtime = "enforce"`).
    #[serde(default = "default_loop_priority")]
    pub loop_priority: i32,
    /// CPU the loop thread is pinned to.
    #[serde(default)]
    pub loop_cpu: Option<usize>,
    /// The Franka Hand, if one is mounted and driven from here.
    #[serde(default)]
    pub hand: Option<crate::hand::HandConfig>,
    /// The robot's state time standing still this long means the link is gone (the FCI sends
    /// a state every millisecond): a fault, well before the loop's own timeouts.
    #[serde(default = "default_state_timeout")]
    pub state_timeout_ms: f64,
    /// The robot's collision reflexes (`setCollisionBehavior`), set at connect.
    #[serde(default)]
    pub collision: Collision,
    /// What the hand carries beyond itself (`setLoad`), set at connect.
    #[serde(default)]
    pub load: Load,
    /// franka-rs' orientation guard: the measured orientation may turn this far from the one
    /// at connect before the loop freezes its target and ends. Its position guard is the
    /// workspace's (the farthest corner of the `[envelope]` box from the start pose, and one
    /// step).
    #[serde(default = "default_max_turn_from_start")]
    pub max_turn_from_start_rad: f64,
}

/// Collision thresholds, used as libfranka's examples do for both the acceleration and the
/// nominal phase, lower and upper alike (`examples_common.cpp`, `setDefaultBehavior`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Collision {
    /// Per joint, N m.
    #[serde(default = "default_joint_thresholds")]
    pub joint_torque_nm: [f64; 7],
    /// Cartesian force (x, y, z, N) and torque (N m).
    #[serde(default = "default_cartesian_thresholds")]
    pub cartesian: [f64; 6],
}

impl Default for Collision {
    fn default() -> Self {
        Collision {
            joint_torque_nm: default_joint_thresholds(),
            cartesian: default_cartesian_thresholds(),
        }
    }
}

fn default_joint_thresholds() -> [f64; 7] {
    [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]
}
fn default_cartesian_thresholds() -> [f64; 6] {
    [20.0, 20.0, 20.0, 25.0, 25.0, 25.0]
}
fn default_max_turn_from_start() -> f64 {
    // franka-rs' own default.
    0.5
}

/// The load on the flange beyond the hand (libfranka `setLoad`): none by default.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Load {
    #[serde(default)]
    pub mass_kg: f64,
    /// Centre of mass in the flange frame, m.
    #[serde(default)]
    pub center_of_mass_m: [f64; 3],
    /// Inertia about the centre of mass, column-major 3x3, kg m^2.
    #[serde(default)]
    pub inertia_kg_m2: [f64; 9],
}

/// The longest a Stop waits for the arm to come to rest before it ends control anyway.
const BRAKE_WAIT: Duration = Duration::from_secs(5);

/// The arm is at rest when every joint turns slower than this, rad/s.
const AT_REST_RAD_S: f64 = 0.005;

fn default_state_timeout() -> f64 {
    // 50 lost states: past FCI's own limit of 20 lost commands in a row, with room for a
    // loaded simulator's hiccups.
    50.0
}

fn default_loop_priority() -> i32 {
    pp_runtime::realtime::MAX_FIFO_PRIORITY
}

fn default_limits() -> [f64; 3] {
    [0.3, 0.5, 20.0]
}
fn default_rotation_limits() -> [f64; 3] {
    [0.5, 1.0, 20.0]
}

/// Cycles after start before `control_command_success_rate` counts (its window is 100 cycles).
const SUCCESS_RATE_WARMUP_CYCLES: u64 = 1000;

/// Loop cycle statistics, written by the observer on franka-rs' real-time thread (atomics only:
/// no lock, no allocation there) and read by the bridge.
pub struct LoopStats {
    pub cycles: AtomicU64,
    last_ns: AtomicU64,
    /// Histogram of cycle periods in 100 us buckets, 0 to 10 ms (the last one open-ended).
    pub period_buckets: [AtomicU64; 100],
    pub max_period_ns: AtomicU64,
    /// The lowest `control_command_success_rate` seen, in parts per million.
    pub min_success_ppm: AtomicU64,
}

impl Default for LoopStats {
    fn default() -> Self {
        Self::new()
    }
}

impl LoopStats {
    pub fn new() -> Self {
        LoopStats {
            cycles: AtomicU64::new(0),
            last_ns: AtomicU64::new(0),
            period_buckets: std::array::from_fn(|_| AtomicU64::new(0)),
            max_period_ns: AtomicU64::new(0),
            min_success_ppm: AtomicU64::new(1_000_000),
        }
    }

    fn observe(&self, success_rate: f64) {
        let now = pp_runtime::monotonic_ns();
        let last = self.last_ns.swap(now, Ordering::Relaxed);
        self.cycles.fetch_add(1, Ordering::Relaxed);
        if last != 0 {
            let period = now.saturating_sub(last);
            let bucket = ((period / 100_000) as usize).min(99);
            self.period_buckets[bucket].fetch_add(1, Ordering::Relaxed);
            self.max_period_ns.fetch_max(period, Ordering::Relaxed);
        }
        // The rate is a moving window that starts empty: judge it once the window has filled.
        if self.cycles.load(Ordering::Relaxed) > SUCCESS_RATE_WARMUP_CYCLES {
            let ppm = (success_rate.clamp(0.0, 1.0) * 1e6) as u64;
            self.min_success_ppm.fetch_min(ppm, Ordering::Relaxed);
        }
    }

    /// The period (ns, bucket upper edge) under which a fraction `q` of the cycles fell.
    pub fn period_quantile_ns(&self, q: f64) -> u64 {
        let counts: Vec<u64> = self
            .period_buckets
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        let mut acc = 0;
        for (i, c) in counts.iter().enumerate() {
            acc += c;
            if total > 0 && acc as f64 >= q * total as f64 {
                return (i as u64 + 1) * 100_000;
            }
        }
        0
    }

    pub fn summary(&self) -> String {
        let cycles = self.cycles.load(Ordering::Relaxed);
        // Before the window has filled there is no minimum to tell: 1.0 would read as "no
        // command lost" in the summary of a loop that ended early, as a fault's often does.
        let success = if cycles > SUCCESS_RATE_WARMUP_CYCLES {
            format!(
                "{:.4}",
                self.min_success_ppm.load(Ordering::Relaxed) as f64 / 1e6
            )
        } else {
            format!("not judged in the first {SUCCESS_RATE_WARMUP_CYCLES} cycles")
        };
        format!(
            "loop cycles {cycles}, period p50 <= {:.1} ms, p99 <= {:.1} ms, max {:.2} ms, min command success rate {success}",
            self.period_quantile_ns(0.5) as f64 / 1e6,
            self.period_quantile_ns(0.99) as f64 / 1e6,
            self.max_period_ns.load(Ordering::Relaxed) as f64 / 1e6,
        )
    }
}

/// State standing still this long makes the bridge ask whether the robot's command port still
/// answers: a refused connection means the controller is gone (a killed process, a rebooted
/// arm), which is a fault at once, well before `state_timeout_ms`.
const PROBE_AFTER_NS: u64 = 15_000_000;

/// How often a stall is probed again. One probe is not enough: a killed controller's listening
/// socket outlives its last state while the kernel tears the process down (a MuJoCo simulator
/// took more than 15 ms here, one run in three), and a probe in that window is accepted.
const PROBE_EVERY_NS: u64 = 10_000_000;

/// Control ending off the service loop: a thread waits for the arm to come to rest on its
/// braking target, then (once the loop has let go of its handle) ends control.
struct Ending {
    /// Set by the thread once the arm is at rest (or the wait ran out): the loop drops its
    /// handle so that the thread can end control.
    at_rest: Arc<AtomicBool>,
    /// The state at the end and the loop's result: its error's text and flags.
    result: crossbeam_channel::Receiver<(Measured, Option<(String, u64)>)>,
}

pub struct FciArm {
    control: Option<Arc<CartesianTargetControl>>,
    ending: Option<Ending>,
    /// The generator's target is where the arm was when Hold began.
    holding: bool,
    hand: Option<crate::hand::Hand>,
    hand_closed: Option<bool>,
    /// The robot's command address, for the liveness probe.
    address: Option<std::net::SocketAddr>,
    /// When (monotonic) the current stall was last probed; 0 while it was not.
    probed_at_ns: u64,
    state_timeout_ns: u64,
    /// The robot's last state time and when (monotonic) it last changed.
    last_robot_time: (u64, u64),
    last_target: Option<([f64; 3], [f64; 4])>,
    last: Measured,
    /// Why the loop ended, once it has.
    pub ended: Option<String>,
    pub stats: Arc<LoopStats>,
}

/// `O_T_EE` (column-major 4x4) as an isometry.
pub fn isometry_from_column_major(m: &[f64; 16]) -> Isometry3<f64> {
    let r = Matrix3::new(m[0], m[4], m[8], m[1], m[5], m[9], m[2], m[6], m[10]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::new(m[12], m[13], m[14]), rot)
}

/// The robot's own reflexes: it stopped itself to protect itself or what it touched.
const REFLEXES: [&str; 8] = [
    "joint_reflex",
    "cartesian_reflex",
    "self_collision_avoidance_violation",
    "force_control_safety_violation",
    "power_limit_violation",
    "tau_J_range_violation",
    "instability_detected",
    "controller_torque_discontinuity",
];

/// The [`robot_errors`] of a motion that ended with `e`, from franka-rs's error kind and the
/// robot's own error flags (`last_motion_errors`), never from the message's words: lost
/// communication, the real-time link's constraints (commands missed), a reflex, or a limit of
/// the motion (a limit or discontinuity of the commanded trajectory, a deviation guard; also
/// what is left when nothing says more).
fn error_flags_of(e: &FrankaError) -> u64 {
    let mut flags = 0;
    match e {
        FrankaError::Network(_) => flags |= robot_errors::CONNECTION_LOST,
        FrankaError::Control(c) => {
            let errors = &c.last_motion_errors;
            if errors.get("communication_constraints_violation") {
                flags |= robot_errors::COMMUNICATION_CONSTRAINT;
            }
            if REFLEXES.iter().any(|r| errors.get(r)) {
                flags |= robot_errors::REFLEX;
            }
            let others = errors
                .names()
                .into_iter()
                .any(|n| n != "communication_constraints_violation" && !REFLEXES.contains(&n));
            if others {
                flags |= robot_errors::MOTION_LIMIT;
            }
        }
        _ => {}
    }
    if flags == 0 {
        robot_errors::MOTION_LIMIT
    } else {
        flags
    }
}

/// Below this share of the last 100 commands received, an aborted motion is first the host's
/// doing: a reflex or discontinuity then comes from the gaps (the robot extrapolates each missed
/// command), not from the trajectory asked for.
const HOST_REAL_TIME_SUCCESS_RATE: f64 = 0.95;

/// The share of the last 100 commands the robot received when it aborted, as libfranka
/// reckons it: the last full state's `control_command_success_rate`, every packet missing
/// since then counted as lost (the final state's own rate is always zero).
fn commands_received(c: &franka::ControlException) -> Option<f64> {
    let [.., before, last] = c.log.as_slice() else {
        return None;
    };
    let lost = last
        .state
        .time
        .as_millis()
        .saturating_sub(before.state.time.as_millis())
        .saturating_sub(1);
    Some(before.state.control_command_success_rate * (1.0 - lost as f64 / 100.0))
}

/// What an operator reads after an abort with commands lost: where to look first.
fn host_hint(rate: f64) -> String {
    format!(
        "; the robot received only {:.0} % of the last 100 commands: this PC did not keep the \
         1 kHz loop in time (a PREEMPT_RT kernel, a CPU of its own: README, On the robot)",
        rate * 100.0
    )
}

impl FciArm {
    /// Connects, sets the robot's protections, and starts Cartesian target control anchored
    /// on the current pose; `workspace` (the `[envelope]` box, min and max) and `step` size
    /// franka-rs' position guard.
    pub fn connect(
        cfg: &FciConfig,
        workspace: ([f64; 3], [f64; 3]),
        step_m: f64,
    ) -> Result<Self, ConnectError> {
        let realtime = match cfg.realtime {
            FciRealtime::Enforce => RealtimeConfig::Enforce,
            FciRealtime::Ignore => RealtimeConfig::Ignore,
        };
        let robot =
            Arc::new(
                Robot::new(&cfg.host, realtime).map_err(|source| ConnectError::Robot {
                    host: cfg.host.clone(),
                    source,
                })?,
            );
        let c = &cfg.collision;
        let (j, x) = (c.joint_torque_nm, c.cartesian);
        robot
            .set_collision_behavior(j, j, j, j, x, x, x, x)
            .map_err(ConnectError::Protections)?;
        let l = &cfg.load;
        robot
            .set_load(l.mass_kg, l.center_of_mass_m, l.inertia_kg_m2)
            .map_err(ConnectError::Protections)?;
        let start = robot.read_once().map_err(ConnectError::Protections)?;
        let guard_m = position_guard(&start.O_T_EE, workspace, step_m);
        let stats = Arc::new(LoopStats::new());
        let observed = stats.clone();
        let limits = |l: [f64; 3]| OtgLimits {
            max_velocity: l[0],
            max_acceleration: l[1],
            max_jerk: l[2],
        };
        let mut options = TargetControlOptions::default()
            .with_limits(limits(cfg.limits))
            .with_rotation_limits(limits(cfg.rotation_limits))
            .with_realtime_priority(Some(cfg.loop_priority))
            .with_cpu(cfg.loop_cpu)
            .with_max_deviation(guard_m)
            .with_max_angular_deviation(cfg.max_turn_from_start_rad);
        if cfg.tracking == Tracking::Robot {
            options = options.with_backend(franka::Backend::RobotController);
        }
        options.observer = Some(Box::new(move |state, _sent| {
            observed.observe(state.control_command_success_rate)
        }));
        let control = robot
            .start_cartesian_target_control(options)
            .map_err(ConnectError::Control)?;
        let first = Self::measure(&control.state(), 0);
        let address = {
            use std::net::ToSocketAddrs;
            let with_port = if cfg.host.contains(':') {
                cfg.host.clone()
            } else {
                format!("{}:1337", cfg.host)
            };
            with_port.to_socket_addrs().ok().and_then(|mut a| a.next())
        };
        let hand = match &cfg.hand {
            Some(h) => Some(crate::hand::Hand::connect(h)?),
            None => None,
        };
        tracing::info!(
            guard_m,
            turn_rad = cfg.max_turn_from_start_rad,
            "the robot's protections are set: collision thresholds, load, deviation guard"
        );
        Ok(FciArm {
            control: Some(Arc::new(control)),
            ending: None,
            holding: false,
            hand,
            hand_closed: None,
            address,
            probed_at_ns: 0,
            state_timeout_ns: (cfg.state_timeout_ms * 1e6) as u64,
            last_robot_time: (u64::MAX, 0),
            last_target: None,
            last: first,
            ended: None,
            stats,
        })
    }

    fn measure(s: &franka::RobotState, error_flags: u64) -> Measured {
        Measured {
            ee: isometry_from_column_major(&s.O_T_EE),
            q_rad: s.q,
            dq_rad_s: s.dq,
            gripper_width_m: 0.0,
            gripper_grasped: false,
            error_flags,
        }
    }

    /// Ends the loop here and records why, waiting for it (the service is ending): braked
    /// first, then settled and joined; an end already under way is waited for.
    fn finish(&mut self) {
        if self.ending.is_none() {
            self.end_control();
        }
        self.control = None;
        if let Some(e) = self.ending.take()
            && let Ok(result) = e.result.recv_timeout(BRAKE_WAIT + Duration::from_secs(5))
        {
            self.take_result(result);
        }
    }

    /// The generator's target becomes where the arm is: it brakes on its jerk-limited
    /// profile (and comes back to that point).
    fn brake(&mut self) {
        if let Some(c) = &self.control {
            let here = isometry_from_column_major(&c.state().O_T_EE);
            let p = here.translation.vector;
            let q = here.rotation.coords;
            let target = ([p.x, p.y, p.z], [q[0], q[1], q[2], q[3]]);
            if let Err(e) = c.set_target(target.0, target.1) {
                tracing::warn!("brake target refused by franka-rs: {e}");
            }
            self.last_target = Some(target);
        }
    }

    /// Brakes, then ends control on a thread of its own once the arm is at rest.
    fn end_control(&mut self) {
        let Some(control) = self.control.clone() else {
            return;
        };
        self.brake();
        let at_rest = Arc::new(AtomicBool::new(false));
        let (tx, rx) = crossbeam_channel::bounded(1);
        let flag = at_rest.clone();
        let spawned = std::thread::Builder::new()
            .name("fci-stop".into())
            .spawn(move || {
                let since = Instant::now();
                while control.is_running() && since.elapsed() < BRAKE_WAIT {
                    let s = control.state();
                    if s.dq.iter().all(|v| v.abs() < AT_REST_RAD_S) {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                flag.store(true, Ordering::Release);
                // The service loop lets go of its handle at its next step.
                let mut handle = control;
                let control = loop {
                    match Arc::try_unwrap(handle) {
                        Ok(c) => break c,
                        Err(h) => {
                            handle = h;
                            std::thread::sleep(Duration::from_millis(2));
                        }
                    }
                };
                let state = control.state();
                let error = control.stop().err().map(|e| {
                    let mut text = e.to_string();
                    if let FrankaError::Control(c) = &e
                        && let Some(rate) = commands_received(c)
                        && rate < HOST_REAL_TIME_SUCCESS_RATE
                    {
                        text.push_str(&host_hint(rate));
                    }
                    (text, error_flags_of(&e))
                });
                let _ = tx.send((Self::measure(&state, 0), error));
            });
        match spawned {
            Ok(_) => {
                self.ending = Some(Ending {
                    at_rest,
                    result: rx,
                })
            }
            Err(e) => {
                // No thread: end it here, as a service that ends would.
                tracing::error!("cannot start the thread that ends control: {e}");
                if let Some(c) = self.control.take().and_then(|c| Arc::try_unwrap(c).ok()) {
                    let _ = c.stop();
                }
            }
        }
    }

    /// The end of control: the state it ended in, and its error if it ended in one.
    fn take_result(&mut self, (measured, error): (Measured, Option<(String, u64)>)) {
        let flags = self.last.error_flags;
        self.last = measured;
        self.last.error_flags = flags;
        if let Some((text, error_flags)) = error {
            self.last.error_flags |= error_flags;
            self.ended = Some(text);
        }
    }

    /// Follows an ending under way: lets go of the handle once the arm is at rest, takes the
    /// result once control has ended.
    fn follow_ending(&mut self) {
        let Some(e) = &self.ending else {
            return;
        };
        if e.at_rest.load(Ordering::Acquire) {
            self.control = None;
        }
        if let Ok(result) = e.result.try_recv() {
            self.ending = None;
            self.take_result(result);
        }
    }
}

/// franka-rs' position guard: the measured position may stray this far from the start pose
/// (`start`, column-major) before the loop ends. The farthest corner of the workspace box
/// from the start, and one step: every target the envelope admits is inside, and the arm
/// cannot stray more than a step out of the box.
pub fn position_guard(start: &[f64; 16], (min, max): ([f64; 3], [f64; 3]), step_m: f64) -> f64 {
    let p = [start[12], start[13], start[14]];
    let far: f64 = (0..3)
        .map(|i| (p[i] - min[i]).abs().max((p[i] - max[i]).abs()).powi(2))
        .sum::<f64>()
        .sqrt();
    far + step_m
}

impl FciArm {
    /// One TCP connection attempt to the command port (5 ms at most): refused means nobody
    /// listens there any more. Only made when the state already stands still.
    fn controller_gone(&mut self, now_ns: u64) -> bool {
        self.probed_at_ns = now_ns;
        let Some(addr) = self.address else {
            return false;
        };
        match std::net::TcpStream::connect_timeout(&addr, std::time::Duration::from_millis(5)) {
            Err(e) => e.kind() == std::io::ErrorKind::ConnectionRefused,
            Ok(_) => false,
        }
    }
}

impl RobotBackend for FciArm {
    fn step(&mut self, now_ns: u64, motion: &Motion) -> Measured {
        if self.ending.is_some() {
            // Braking, then ending control on its thread: only the arm's state is read.
            self.follow_ending();
            if let Some(c) = &self.control {
                self.last = Self::measure(&c.state(), self.last.error_flags);
            }
            return self.last;
        }
        let running = self.control.as_ref().is_some_and(|c| c.is_running());
        if self.control.is_some() && !running {
            // The loop ended by itself: a fault.
            self.finish();
            if self.ended.is_none() {
                self.ended = Some("the control loop ended".into());
                self.last.error_flags |= robot_errors::CONNECTION_LOST;
            }
            return self.last;
        }
        match motion {
            Motion::Follow {
                target,
                gripper_close,
                ..
            } => {
                self.holding = false;
                if let Some(h) = &self.hand
                    && self.hand_closed != Some(*gripper_close)
                {
                    h.command(*gripper_close);
                    self.hand_closed = Some(*gripper_close);
                }
                let p = target.translation.vector;
                let q = target.rotation.coords; // [x, y, z, w]
                let wanted = ([p.x, p.y, p.z], [q[0], q[1], q[2], q[3]]);
                if self.last_target != Some(wanted) {
                    if let Some(c) = &self.control
                        && let Err(e) = c.set_target(wanted.0, wanted.1)
                    {
                        // Not a fault of the arm: the target is refused and the last one stands.
                        tracing::warn!("target refused by franka-rs: {e}");
                    }
                    self.last_target = Some(wanted);
                }
            }
            // Brake: the target becomes where the arm is, once, as the Hold begins.
            Motion::Hold => {
                if !self.holding {
                    self.brake();
                    self.holding = true;
                }
            }
            Motion::Stop => {
                self.end_control();
                return self.last;
            }
        }
        if let Some(c) = &self.control {
            let state = c.state();
            let robot_time = state.time.as_millis();
            let stale_ns = now_ns.saturating_sub(self.last_robot_time.1);
            if robot_time != self.last_robot_time.0 || self.last_robot_time.1 == 0 {
                self.last_robot_time = (robot_time, now_ns);
                self.probed_at_ns = 0;
            } else if stale_ns > PROBE_AFTER_NS
                && now_ns.saturating_sub(self.probed_at_ns) >= PROBE_EVERY_NS
                && self.controller_gone(now_ns)
            {
                self.ended = Some(format!(
                    "no robot state for {} ms and the robot refuses connections: the controller is gone",
                    stale_ns / 1_000_000
                ));
                self.control = None;
                self.last.error_flags |= robot_errors::CONNECTION_LOST;
                return self.last;
            } else if stale_ns > self.state_timeout_ns {
                self.ended = Some(format!(
                    "no robot state for {} ms: the link to the robot is gone",
                    now_ns.saturating_sub(self.last_robot_time.1) / 1_000_000
                ));
                self.control = None; // the loop thread ends on its own timeouts; do not wait for it
                self.last.error_flags |= robot_errors::CONNECTION_LOST;
                return self.last;
            }
            self.last = Self::measure(&state, 0);
            if let Some(h) = &self.hand {
                self.last.gripper_width_m = h.width_m();
                self.last.gripper_grasped = h.grasped();
                if h.failed() {
                    self.last.error_flags |= robot_errors::GRIPPER;
                }
            }
        }
        self.last
    }

    fn name(&self) -> &'static str {
        "fci"
    }

    fn fault_reason(&self) -> Option<&str> {
        self.ended.as_deref()
    }

    fn loop_summary(&self) -> Option<String> {
        Some(self.stats.summary())
    }

    fn shutdown(&mut self) -> Option<String> {
        self.finish();
        Some(self.stats.summary())
    }

    fn in_control(&self) -> bool {
        self.ending.is_none() && self.control.as_ref().is_some_and(|c| c.is_running())
    }
}

impl Drop for FciArm {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use franka::{ControlException, Errors};

    /// A motion the robot aborted with the flags `names` set.
    fn aborted(names: &[&str]) -> FrankaError {
        let mut errors = Errors::default();
        for n in names {
            errors.0[Errors::index_of(n).expect("a libfranka error name")] = true;
        }
        // The message says "limit" and "reflex": the words must not decide.
        let mut c = ControlException::new(
            "libfranka: Move command aborted: motion aborted by reflex! [limit]",
        );
        c.last_motion_errors = errors;
        FrankaError::Control(c)
    }

    /// An abort whose log ends with states at these robot times (ms), each reporting `rate`.
    fn aborted_after(times_ms: &[u64], rate: f64) -> ControlException {
        let mut c =
            ControlException::new("libfranka: Move command aborted: motion aborted by reflex!");
        c.log = times_ms
            .iter()
            .map(|&t| franka::Record {
                state: franka::RobotState {
                    time: franka::Duration::from_millis(t),
                    control_command_success_rate: rate,
                    ..Default::default()
                },
                command: None,
            })
            .collect();
        c
    }

    #[test]
    fn the_summary_claims_no_success_rate_before_its_window_filled() {
        let stats = LoopStats::new();
        for _ in 0..400 {
            stats.observe(0.0);
        }
        let early = stats.summary();
        assert!(early.contains("not judged"), "{early}");
        for _ in 0..SUCCESS_RATE_WARMUP_CYCLES {
            stats.observe(0.9);
        }
        let later = stats.summary();
        assert!(
            later.ends_with("min command success rate 0.9000"),
            "{later}"
        );
    }

    #[test]
    fn an_abort_after_lost_commands_names_the_host_as_the_place_to_look() {
        // 4 packets missing between the last two states: 0.97 of the window, less 4 %.
        let rate = commands_received(&aborted_after(&[10, 11, 16], 0.97)).unwrap();
        assert!((rate - 0.97 * 0.96).abs() < 1e-12, "{rate}");
        assert!(rate < HOST_REAL_TIME_SUCCESS_RATE);
        assert!(
            host_hint(rate).contains("received only 93 %"),
            "{}",
            host_hint(rate)
        );
        // Every command in: the trajectory, not the host, is the suspect.
        let rate = commands_received(&aborted_after(&[10, 11, 12], 1.0)).unwrap();
        assert!(rate >= HOST_REAL_TIME_SUCCESS_RATE);
        // No log to reckon from: nothing is claimed.
        assert_eq!(commands_received(&aborted_after(&[12], 1.0)), None);
    }

    #[test]
    fn robot_errors_come_from_the_error_kind_and_the_robots_flags_not_the_words() {
        use robot_errors::*;
        assert_eq!(error_flags_of(&aborted(&["cartesian_reflex"])), REFLEX);
        assert_eq!(
            error_flags_of(&aborted(&["communication_constraints_violation"])),
            COMMUNICATION_CONSTRAINT
        );
        assert_eq!(
            error_flags_of(&aborted(&[
                "cartesian_motion_generator_velocity_discontinuity"
            ])),
            MOTION_LIMIT
        );
        assert_eq!(
            error_flags_of(&aborted(&[
                "joint_reflex",
                "communication_constraints_violation"
            ])),
            REFLEX | COMMUNICATION_CONSTRAINT
        );
        // A deviation guard, or an abort the robot gives no flag for: a limit of the motion.
        assert_eq!(error_flags_of(&aborted(&[])), MOTION_LIMIT);
        assert_eq!(
            error_flags_of(&FrankaError::Network(
                "libfranka: UDP receive: Timeout".into()
            )),
            CONNECTION_LOST
        );
        // A "connection" in another kind's message is not a lost connection.
        assert_eq!(
            error_flags_of(&FrankaError::Command(
                "connection refused by the arm's mode".into()
            )),
            MOTION_LIMIT
        );
    }

    #[test]
    fn the_position_guard_reaches_the_farthest_corner_of_the_box_and_a_step_on() {
        let mut start = [0.0; 16];
        start[12..15].copy_from_slice(&[0.5, 0.0, 0.35]);
        let g = position_guard(&start, ([0.25, -0.35, 0.05], [0.75, 0.35, 0.65]), 0.05);
        let far = (0.25f64.powi(2) + 0.35f64.powi(2) + 0.30f64.powi(2)).sqrt();
        assert!((g - (far + 0.05)).abs() < 1e-12, "{g}");
    }
}
