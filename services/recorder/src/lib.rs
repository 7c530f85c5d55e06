//! `pp-recorder`: every topic of a deployment into MCAP files that Foxglove opens as they are
//! (its well-known schemas), and the same channels live over Foxglove's WebSocket protocol.
//!
//! A service of its own, off the control path: nothing on the 6 Hz cycle waits for it. It
//! copies frames out of shared memory and hands them to a writer thread ([`writer`]); behind,
//! it drops views (counted), never points, commands or verdicts while its queue has room. A
//! failed write (a full disk) stops the recording and turns its heartbeat Degraded; the robot
//! goes on.

pub mod config;
pub mod file;
pub mod live_gate;
pub mod messages;
pub mod prescan;
pub mod replay;
pub mod writer;

pub use config::RecorderConfig;

/// The channels a replay and a reader of the files rely on (the rest are for viewing).
pub mod topics {
    use shared_types::method::VIEWS;

    /// The views' names in the topics: `/camera/left/...`, `/camera/right/...`.
    pub const VIEW_NAMES: [&str; VIEWS] = ["left", "right"];
    /// A stereo frame's header ([`crate::messages::CameraFrame`]), just before its two views.
    pub const CAMERA_FRAME: &str = "/camera/frame";
    /// Every KeypointFrame the tracker published ([`crate::messages::Cycle`]).
    pub const TRACKER_CYCLE: &str = "/tracker/cycle";
    /// Every RobotState the bridge published ([`crate::messages::Robot`]).
    pub const ROBOT_STATE: &str = "/robot/state";

    /// `/camera/left/<suffix>`, `/camera/right/<suffix>`.
    pub fn per_view(suffix: &str) -> [String; VIEWS] {
        VIEW_NAMES.map(|v| format!("/camera/{v}/{suffix}"))
    }
}
