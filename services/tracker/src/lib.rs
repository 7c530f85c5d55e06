//! The tracker service: one [`KeypointFrame`] per [`StereoFrame`], with the robot points computed
//! from the latest [`RobotState`] and the stamps of the camera frame carried on.
//!
//! With `object_points > 0`, the object points come from [`objects::ObjectTracker`]
//! (correspondence with the annotated reference on the first frame, then each rigid body's
//! pose from its points and surface corners in both views, the robot's hand as a known
//! occluder and carrier), built from the configuration by [`setup::instance_trackers`] (one per annotated instance of the
//! objects, [`instances::InstanceChoice`] taking the one the first frame matches best). The point
//! tracker is OpenCV's LK or an ONNX model ([`onnx_tracker`]); correspondence is SIFT/ORB or
//! learned features ([`onnx_features`]).

#![forbid(unsafe_code)]

pub mod annotation;
pub mod body;
pub mod config;
pub mod consistent;
pub mod correspond;
pub mod history;
pub mod instances;
pub mod lk;
pub mod objects;
pub mod occluder;
mod onnx;
pub mod onnx_features;
pub mod onnx_tracker;
pub mod patch;
pub mod reacquire;
pub mod setup;
pub mod tracking;

use pp_geometry::{GripperState, isometry_from_pose, robot_points};
use shared_types::{KeypointFrame, RobotState, StereoFrame, TrackingStatus};

pub use config::TrackerConfig;

/// Fills `out` for `frame` given the newest robot state. Allocation-free.
pub fn build_keypoints(frame: &StereoFrame, robot: &RobotState, out: &mut KeypointFrame) {
    let gripper = GripperState::of_robot(robot.gripper_width_m, robot.gripper_grasped != 0);
    out.cycle_id = frame.header.cycle_id;
    out.epoch = pp_runtime::process_epoch();
    out.frame_seq = frame.header.frame_seq;
    out.stamps = frame.header.stamps;
    out.robot_state_seq = robot.seq;
    out.robot_points_m = robot_points(&isometry_from_pose(&robot.ee_pose), gripper);
    out.object_points_m = [[0.0; 3]; shared_types::method::MAX_OBJECT_POINTS];
    out.object_reprojection_px = [0.0; shared_types::method::MAX_OBJECT_POINTS];
    out.object_count = 0;
    out.object_visible_mask = 0;
    out.tracking = TrackingStatus::Ok as u32;
    out.gripper_closed = (gripper == GripperState::Closed) as u32;
    out.view_flags = frame.header.view_flags;
    out.stamps.t_tracked_ns = pp_runtime::monotonic_ns();
}

/// Writes the object points of `report` into `out` (after [`build_keypoints`]).
pub fn fill_objects(report: &objects::ObjectReport, out: &mut KeypointFrame) {
    out.object_points_m = report.points_m;
    out.object_reprojection_px = report.reprojection_px;
    out.object_count = report.count as u32;
    out.object_visible_mask = report.visible_mask;
    out.tracking = report.status as u32;
    out.stamps.t_tracked_ns = pp_runtime::monotonic_ns();
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::view_flags;

    #[test]
    fn the_keypoints_carry_the_frames_view_flags_and_stamps() {
        let mut frame: Box<StereoFrame> = shared_types::zeroed_box();
        frame.header.cycle_id = 7;
        frame.header.view_flags = [view_flags::FROZEN, view_flags::DROPPED];
        frame.header.stamps.t_capture_ns = [100, 120];
        let mut robot: RobotState = shared_types::zeroed();
        robot.ee_pose = shared_types::Pose::IDENTITY;
        let mut out: KeypointFrame = shared_types::zeroed();
        build_keypoints(&frame, &robot, &mut out);
        assert_eq!(out.view_flags, [view_flags::FROZEN, view_flags::DROPPED]);
        assert_eq!(out.cycle_id, 7);
        assert_eq!(out.stamps.t_capture_ns, [100, 120]);
        assert!(out.stamps.t_tracked_ns > 0);
    }

    #[test]
    fn a_gripper_closed_on_a_wide_object_is_closed() {
        let mut robot: RobotState = shared_types::zeroed();
        robot.ee_pose = shared_types::Pose::IDENTITY;
        let frame: Box<StereoFrame> = shared_types::zeroed_box();
        let mut out: KeypointFrame = shared_types::zeroed();
        robot.gripper_width_m = 0.052;
        build_keypoints(&frame, &robot, &mut out);
        assert_eq!(out.gripper_closed, 0, "open, 5 cm apart, holding nothing");
        let open = out.robot_points_m;
        robot.gripper_grasped = 1;
        build_keypoints(&frame, &robot, &mut out);
        assert_eq!(out.gripper_closed, 1, "closed on a bottle 5 cm across");
        assert_ne!(out.robot_points_m, open, "the finger points move in");
        robot.gripper_grasped = 0;
        robot.gripper_width_m = 0.01;
        build_keypoints(&frame, &robot, &mut out);
        assert_eq!(out.gripper_closed, 1, "closed on nothing");
    }
}
