//! The frames of DESIGN section 3. All are plain old data: `#[repr(C)]`, no padding (asserted
//! at compile time in [`crate::layout`]), every bit pattern of every field valid, so that a
//! frame can be written in place into a loaned shared-memory sample.

use core::mem::size_of;

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::method::{CHUNK_LEN, IMAGE_BYTES, MAX_OBJECT_POINTS, ROBOT_POINTS, VIEWS};
use crate::names::Topic;

/// A `CLOCK_MONOTONIC` time stamp in nanoseconds, the same clock in every process of a host.
pub type MonoNs = u64;

/// `cycle_id` of a frame that does not start a control cycle.
pub const NO_CYCLE: u64 = u64::MAX;

/// The start of a publishing process: the `CLOCK_MONOTONIC` time its service started, so each
/// restart of a service on a host has a larger epoch than the last. Every frame carries its
/// publisher's; a consumer that sees it change knows the peer restarted (its sequence numbers
/// and cycle ids start over) and re-synchronises instead of rejecting what follows as old.
pub type Epoch = u64;

/// A control frame's message authentication code: the first 16 bytes of HMAC-SHA256, under
/// the publisher's key, of every byte of the frame before it (`pp_runtime::auth`). The last
/// field of the frames that move the arm (`SafetyVerdict`, `TargetCommand`).
pub type Mac = [u8; 16];

/// A payload that may be written in place into shared memory.
///
/// # Safety
/// Implementors are `#[repr(C)]` plain old data without padding, for which every bit pattern is
/// a valid value (integers, floats and arrays of them). [`crate::layout`] checks the padding of
/// the frames.
pub unsafe trait PlainData: ZeroCopySend + core::fmt::Debug + Sized + 'static {}

/// The bytes of a plain-data frame, as they lie in shared memory and on the wire.
pub fn bytes_of<T: PlainData>(frame: &T) -> &[u8] {
    // SAFETY: PlainData is repr(C) plain old data without padding: every byte of it is
    // initialised, and the slice covers exactly the frame.
    unsafe { core::slice::from_raw_parts((frame as *const T).cast::<u8>(), size_of::<T>()) }
}

/// The bytes of a plain-data frame, to be written: any bytes are a valid frame.
pub fn bytes_of_mut<T: PlainData>(frame: &mut T) -> &mut [u8] {
    // SAFETY: as `bytes_of`; and every bit pattern is a valid value of a PlainData type, so
    // whatever is written leaves a valid frame. The borrow is unique.
    unsafe { core::slice::from_raw_parts_mut((frame as *mut T).cast::<u8>(), size_of::<T>()) }
}

/// A plain-data value of all zeros (for a large frame, box it where it is made).
pub fn zeroed<T: PlainData>() -> T {
    // SAFETY: every bit pattern, all zeros included, is a valid value of a PlainData type.
    unsafe { core::mem::zeroed() }
}

/// A plain-data value of all zeros on the heap, made there (a 1.8 MB `StereoFrame` must never
/// pass through a stack).
pub fn zeroed_box<T: PlainData>() -> Box<T> {
    // SAFETY: every bit pattern, all zeros included, is a valid value of a PlainData type.
    unsafe { Box::<T>::new_zeroed().assume_init() }
}

/// A frame type of the wire contract: its topic and its layout version.
pub trait Frame: PlainData {
    /// The publish-subscribe service this frame travels on.
    const TOPIC: Topic;
    /// Bumped whenever the layout changes; also part of the iceoryx2 type name.
    const LAYOUT_VERSION: u32;
}

/// A rigid pose: position in metres, orientation as a unit quaternion `[x, y, z, w]`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Pose {
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        position_m: [0.0; 3],
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    pub fn is_finite(&self) -> bool {
        self.position_m
            .iter()
            .chain(&self.orientation_xyzw)
            .all(|v| v.is_finite())
    }
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

/// The stamps of one control cycle. Each stage copies its input's stamps and adds its own, so
/// that a [`TargetCommand`] carries the latency breakdown of its whole cycle. Zero: not yet set.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub struct CycleStamps {
    /// Capture time of each view (camera exposure end, or its best estimate).
    pub t_capture_ns: [MonoNs; VIEWS],
    pub t_camera_publish_ns: MonoNs,
    pub t_tracked_ns: MonoNs,
    pub t_action_ns: MonoNs,
    pub t_command_ns: MonoNs,
    /// Time the bridge accepted the command (filled on the bridge side, reported in RobotState).
    pub t_bridge_ns: MonoNs,
    /// The episode the cycle belongs to (the simulator's evaluation counts them from 1; 0: a
    /// run that is not divided into episodes). A stage that sees it change starts afresh: the
    /// tracker initialises from its annotation, the policy forgets its history, the controller
    /// and the watchdog start from Hold.
    pub episode: u64,
    /// The [`Epoch`] of the camera that started the cycle: a cycle is named by
    /// `(cycle_epoch, cycle_id)`, since a restarted camera counts its cycles from 1 again.
    pub cycle_epoch: Epoch,
}

impl CycleStamps {
    /// The later of the two capture stamps: the cycle's deadline counts from here.
    pub fn t_capture_latest_ns(&self) -> MonoNs {
        self.t_capture_ns[0].max(self.t_capture_ns[1])
    }
}

/// Per-view condition bits of a [`StereoHeader`].
pub mod view_flags {
    /// The view delivered no new image for this frame; the previous one is repeated.
    pub const DROPPED: u32 = 1 << 0;
    /// The view's image is identical to its previous one (a frozen driver).
    pub const FROZEN: u32 = 1 << 1;
    /// The view's capture stamp is further than the pairing tolerance from the other view's.
    pub const LATE: u32 = 1 << 2;
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub struct StereoHeader {
    pub frame_seq: u64,
    /// The control cycle this frame starts, or [`NO_CYCLE`].
    pub cycle_id: u64,
    pub stamps: CycleStamps,
    /// [`view_flags`] per view.
    pub view_flags: [u32; VIEWS],
    pub width: u32,
    pub height: u32,
}

// SAFETY: repr(C), integers only, no padding (layout.rs: its size is the sum of its fields').
// Plain data on its own as well as in a StereoFrame, for what writes or reads a header alone.
unsafe impl PlainData for StereoHeader {}

/// Two 640x480 RGB8 views paired by capture time (about 1.8 MB).
#[repr(C)]
#[derive(Debug, ZeroCopySend)]
#[type_name("pointpolicy::StereoFrame.v3")]
pub struct StereoFrame {
    pub header: StereoHeader,
    /// Row-major RGB8, `IMAGE_WIDTH * IMAGE_HEIGHT * 3` bytes per view.
    pub images: [[u8; IMAGE_BYTES]; VIEWS],
}

// SAFETY: repr(C), integers and floats only, no padding (layout.rs).
unsafe impl PlainData for StereoFrame {}

impl Frame for StereoFrame {
    const TOPIC: Topic = Topic::Stereo;
    const LAYOUT_VERSION: u32 = 3;
}

/// Robot operating mode reported by the bridge.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotMode {
    Idle = 0,
    Moving = 1,
    Holding = 2,
    Stopped = 3,
    Faulted = 4,
}

/// Robot error bits of [`RobotState::error_flags`].
pub mod robot_errors {
    pub const REFLEX: u64 = 1 << 0;
    pub const COMMUNICATION_CONSTRAINT: u64 = 1 << 1;
    pub const CONNECTION_LOST: u64 = 1 << 2;
    pub const MOTION_LIMIT: u64 = 1 << 3;
    pub const GRIPPER: u64 = 1 << 4;
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pointpolicy::RobotState.v4")]
pub struct RobotState {
    pub seq: u64,
    /// The bridge's [`Epoch`].
    pub epoch: Epoch,
    pub t_ns: MonoNs,
    /// End-effector pose in the base frame (libfranka's `O_T_EE`).
    pub ee_pose: Pose,
    pub q_rad: [f64; 7],
    pub dq_rad_s: [f64; 7],
    pub gripper_width_m: f64,
    /// 1 when the hand holds an object.
    pub gripper_grasped: u32,
    /// [`RobotMode`] as u32.
    pub mode: u32,
    /// [`robot_errors`] bits.
    pub error_flags: u64,
    /// The last [`TargetCommand::seq`] the bridge accepted.
    pub last_command_seq: u64,
    /// Stamps of the last accepted command, completed with `t_bridge_ns`.
    pub last_command_stamps: CycleStamps,
    /// The target the arm follows or holds: the bridge's last accepted target, the step
    /// reference of the safety envelope for the controller as for the bridge. The arm's pose
    /// where `has_target` is 0.
    pub target_pose: Pose,
    /// 1 when `target_pose` is a target the bridge accepted (in the episode of
    /// `last_command_stamps`, since its last reset); 0: none, the arm's pose is the reference.
    pub has_target: u32,
    /// 1 while the bridge commands the arm (it can hold it); 0 once control has ended (the
    /// `fci` backend after a Stop, until the bridge is restarted). A reset needs 1.
    pub in_control: u32,
}

// SAFETY: repr(C), integers and floats only, no padding (layout.rs).
unsafe impl PlainData for RobotState {}

impl Frame for RobotState {
    const TOPIC: Topic = Topic::RobotState;
    const LAYOUT_VERSION: u32 = 4;
}

/// Tracker condition of a [`KeypointFrame`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackingStatus {
    Ok = 0,
    /// Fewer visible points than configured, but enough to go on.
    Degraded = 1,
    /// Too few visible points or reprojection error above threshold: the watchdog holds.
    Lost = 2,
    Initialising = 3,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pointpolicy::KeypointFrame.v4")]
pub struct KeypointFrame {
    pub cycle_id: u64,
    /// The tracker's [`Epoch`].
    pub epoch: Epoch,
    pub frame_seq: u64,
    pub stamps: CycleStamps,
    /// [`RobotState::seq`] the robot points were computed from.
    pub robot_state_seq: u64,
    /// Robot key points, base frame, metres (DESIGN 6, point 0 first).
    pub robot_points_m: [[f64; 3]; ROBOT_POINTS],
    /// Object key points, base frame, metres; the first `object_count` are used.
    pub object_points_m: [[f64; 3]; MAX_OBJECT_POINTS],
    /// Mean reprojection error per object point over the views, pixels.
    pub object_reprojection_px: [f32; MAX_OBJECT_POINTS],
    pub object_count: u32,
    /// Bit i set: object point i was seen in both views and triangulated.
    pub object_visible_mask: u32,
    /// [`TrackingStatus`] as u32.
    pub tracking: u32,
    /// 1 when the gripper is closed.
    pub gripper_closed: u32,
    /// The camera's [`view_flags`] of the frame the points come from (a dropped or frozen view
    /// means the points are not of now: the watchdog holds).
    pub view_flags: [u32; VIEWS],
}

// SAFETY: repr(C), integers and floats only, no padding (layout.rs).
unsafe impl PlainData for KeypointFrame {}

impl Frame for KeypointFrame {
    const TOPIC: Topic = Topic::Keypoints;
    const LAYOUT_VERSION: u32 = 4;
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pointpolicy::ActionFrame.v3")]
pub struct ActionFrame {
    pub cycle_id: u64,
    /// The policy's [`Epoch`].
    pub epoch: Epoch,
    pub stamps: CycleStamps,
    /// End-effector target after points -> pose back-tracking and temporal ensembling.
    pub target_pose: Pose,
    /// 1: close the gripper.
    pub gripper_close: u32,
    pub _reserved: u32,
    /// The predicted chunk: robot points for the next [`CHUNK_LEN`] cycles, base frame, metres.
    pub chunk_robot_points_m: [[[f32; 3]; ROBOT_POINTS]; CHUNK_LEN],
    /// De-normalised gripper value per chunk step.
    pub chunk_gripper: [f32; CHUNK_LEN],
}

// SAFETY: repr(C), integers and floats only, no padding (layout.rs).
unsafe impl PlainData for ActionFrame {}

impl Frame for ActionFrame {
    const TOPIC: Topic = Topic::Action;
    const LAYOUT_VERSION: u32 = 3;
}

/// What the safety envelope did to a [`TargetCommand`].
pub mod command_flags {
    pub const CLAMPED_WORKSPACE: u32 = 1 << 0;
    pub const CLAMPED_TRANSLATION_STEP: u32 = 1 << 1;
    pub const CLAMPED_ROTATION_STEP: u32 = 1 << 2;
    pub const GRIPPER_DEBOUNCED: u32 = 1 << 3;
    /// The arm holds its target while the gripper closes or opens.
    pub const GRIPPER_WAIT: u32 = 1 << 4;
    /// Brought nearer to where the arm is (the envelope's `max_from_arm_m`, `_rad`).
    pub const CLAMPED_NEAR_ARM: u32 = 1 << 5;
    /// The action was rejected; the pose repeats the last safe target.
    pub const REJECTED: u32 = 1 << 8;
    pub const REJECTED_NON_FINITE: u32 = 1 << 9;
    pub const REJECTED_STALE: u32 = 1 << 10;
    pub const REJECTED_OUT_OF_ORDER: u32 = 1 << 11;
    pub const REJECTED_NOT_RUNNING: u32 = 1 << 12;
    /// No pose on the way to the action is inside the envelope (the arm is outside the box,
    /// or far from its last target).
    pub const REJECTED_OUTSIDE: u32 = 1 << 13;
    /// On the simulator's command topic only: stop where the hand is (the bridge holds or stops).
    pub const SIM_HOLD_HERE: u32 = 1 << 16;
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pointpolicy::TargetCommand.v4")]
pub struct TargetCommand {
    /// Counts from 1 in each [`Self::epoch`].
    pub seq: u64,
    /// The controller's [`Epoch`].
    pub epoch: Epoch,
    pub cycle_id: u64,
    pub stamps: CycleStamps,
    /// End-effector target in the base frame, inside the safety envelope.
    pub pose: Pose,
    /// 1: close the gripper.
    pub gripper_close: u32,
    /// [`command_flags`] bits.
    pub flags: u32,
    /// The controller's MAC over every byte before it ([`Mac`]); zero on the simulator's
    /// command topic, which nothing judges by.
    pub mac: Mac,
}

// SAFETY: repr(C), integers and floats only, no padding (layout.rs).
unsafe impl PlainData for TargetCommand {}

impl Frame for TargetCommand {
    const TOPIC: Topic = Topic::Target;
    const LAYOUT_VERSION: u32 = 4;
}

/// The safety state of DESIGN section 5.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum SafetyState {
    Run = 0,
    /// Keep the last safe target; accept no new one.
    Hold = 1,
    /// End motion control; latches until an explicit reset.
    Stop = 2,
}

/// Why the watchdog is in its state.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VerdictReason {
    AllHealthy = 0,
    Startup = 1,
    MissedDeadline = 2,
    StaleHeartbeat = 3,
    StaleCamera = 4,
    TrackingLost = 5,
    ServiceFault = 6,
    BridgeFault = 7,
    ConsecutiveMisses = 8,
    OperatorStop = 9,
    /// A control-side service (controller, bridge) came back as a new process without having
    /// said it was stopping: a Stop, however fast it came back.
    ServiceRestarted = 10,
    /// The watchdog's last verdict at a clean shutdown: Hold; its successor is no restart.
    WatchdogStopping = 11,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("pointpolicy::SafetyVerdict.v3")]
pub struct SafetyVerdict {
    pub seq: u64,
    /// The watchdog's [`Epoch`].
    pub epoch: Epoch,
    pub t_ns: MonoNs,
    /// The last cycle the watchdog judged.
    pub cycle_id: u64,
    /// [`SafetyState`] as u32.
    pub state: u32,
    /// [`VerdictReason`] as u32.
    pub reason: u32,
    /// [`crate::ServiceId`] the reason is about, 0 for none.
    pub source: u32,
    pub _reserved: u32,
    /// The watchdog's MAC over every byte before it ([`Mac`]).
    pub mac: Mac,
}

// SAFETY: repr(C), integers and floats only, no padding (layout.rs).
unsafe impl PlainData for SafetyVerdict {}

impl Frame for SafetyVerdict {
    const TOPIC: Topic = Topic::Verdict;
    const LAYOUT_VERSION: u32 = 3;
}

/// A service's own view of its health.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServiceState {
    Starting = 0,
    Running = 1,
    /// Working, but something the watchdog should know (tracking degraded, view frozen).
    Degraded = 2,
    /// Cannot do its job; the watchdog holds or stops.
    Faulted = 3,
    Stopping = 4,
}

/// Counters every service reports; their meaning per service is in its docs.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub struct ServiceCounters {
    /// Inputs handled (frames, actions, commands).
    pub handled: u64,
    /// Inputs rejected (malformed, stale, out of order, unsafe).
    pub rejected: u64,
    /// Inputs clamped or otherwise altered.
    pub clamped: u64,
    /// Deadlines missed or outputs late.
    pub late: u64,
    /// Restarted peers seen (a new [`Epoch`] on an input) and re-synchronised to.
    pub resyncs: u64,
}

/// The policy's [`Heartbeat::fault`] codes: why its last cycle published no action.
pub mod policy_faults {
    /// The model's output held NaN or an infinity.
    pub const NON_FINITE: u32 = 1;
    /// The output was far outside the training range, or its points had no pose.
    pub const OUT_OF_RANGE: u32 = 2;
    /// The observation lacked object points the model needs.
    pub const OBJECT_POINTS: u32 = 3;
    /// The model could not be run.
    pub const INFERENCE: u32 = 4;
}

/// The gateway's [`Heartbeat::fault`] codes.
pub mod gateway_faults {
    /// A peer host has not answered its clock within `[gateway] link_timeout_ms`: the link is
    /// down (or the peer stopped or hangs), and nothing of that peer is of now. The gateway is
    /// Faulted, which the watchdog answers with a Hold.
    pub const PEER_SILENT: u32 = 1;
}

/// The control-side services' [`Heartbeat::fault`] codes, beside the bridge's
/// [`robot_errors`] bits (which fit in the low 8 bits).
pub mod safety_faults {
    /// A Stop could not be written to the latch: the service stays in Stop until it ends.
    pub const LATCH_UNWRITABLE: u32 = 1 << 31;
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("pointpolicy::Heartbeat.v3")]
pub struct Heartbeat {
    pub seq: u64,
    /// The service's [`Epoch`]: with `pid`, which process of the service this is.
    pub epoch: Epoch,
    pub t_ns: MonoNs,
    pub last_cycle_id: u64,
    /// [`crate::ServiceId`] as u32.
    pub service: u32,
    /// [`ServiceState`] as u32.
    pub state: u32,
    /// Service-specific fault code, 0 for none.
    pub fault: u32,
    pub pid: u32,
    pub counters: ServiceCounters,
    /// The service's MAC over every byte before it ([`Mac`]): the watchdog judges by signed
    /// heartbeats only.
    pub mac: Mac,
}

// SAFETY: repr(C), integers and floats only, no padding (layout.rs).
unsafe impl PlainData for Heartbeat {}

impl Frame for Heartbeat {
    const TOPIC: Topic = Topic::Heartbeat;
    const LAYOUT_VERSION: u32 = 3;
}

/// Wire enums are carried as u32; an unknown value is an error the receiver counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownWireValue {
    pub what: &'static str,
    pub value: u32,
}

impl core::fmt::Display for UnknownWireValue {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "unknown {} value {}", self.what, self.value)
    }
}

impl std::error::Error for UnknownWireValue {}

macro_rules! wire_enum {
    ($t:ident { $($v:ident),* $(,)? }) => {
        impl TryFrom<u32> for $t {
            type Error = UnknownWireValue;
            fn try_from(value: u32) -> Result<Self, Self::Error> {
                $( if value == $t::$v as u32 { return Ok($t::$v); } )*
                Err(UnknownWireValue { what: stringify!($t), value })
            }
        }
    };
}

wire_enum!(RobotMode {
    Idle,
    Moving,
    Holding,
    Stopped,
    Faulted
});
wire_enum!(TrackingStatus {
    Ok,
    Degraded,
    Lost,
    Initialising
});
wire_enum!(SafetyState { Run, Hold, Stop });
wire_enum!(VerdictReason {
    AllHealthy,
    Startup,
    MissedDeadline,
    StaleHeartbeat,
    StaleCamera,
    TrackingLost,
    ServiceFault,
    BridgeFault,
    ConsecutiveMisses,
    OperatorStop,
    ServiceRestarted,
    WatchdogStopping,
});
wire_enum!(ServiceState {
    Starting,
    Running,
    Degraded,
    Faulted,
    Stopping
});

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_enums_round_trip_and_reject_unknown_values() {
        for s in [SafetyState::Run, SafetyState::Hold, SafetyState::Stop] {
            assert_eq!(SafetyState::try_from(s as u32), Ok(s));
        }
        let err = SafetyState::try_from(7).unwrap_err();
        assert_eq!(err.to_string(), "unknown SafetyState value 7");
        assert!(ServiceState::try_from(5).is_err());
    }

    #[test]
    fn stereo_frame_is_two_vga_rgb_views() {
        assert_eq!(
            core::mem::size_of::<[[u8; IMAGE_BYTES]; VIEWS]>(),
            2 * 640 * 480 * 3
        );
        assert!(core::mem::size_of::<StereoFrame>() < 1_850_000);
    }
}
