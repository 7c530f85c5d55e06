//! The 9 robot key points of Point Policy (DESIGN 6, from the reference implementation).
//!
//! `T = T_base_ee * Tshift` with `Tshift` a translation of -0.127 m along the end-effector z axis;
//! point 0 is the origin of `T`, the other 8 are `T` applied to fixed offsets: the two finger tips
//! (which move with the gripper state), then two rows of three points along the hand.

use nalgebra::{Isometry3, Point3, Translation3};
use shared_types::method::ROBOT_POINTS;

/// Offset of the robot-point frame from the end-effector frame, metres along EE z (DESIGN 6).
pub const TSHIFT_Z_M: f64 = -0.127;

/// Finger tip lateral offset when open, metres (DESIGN 6).
pub const FINGER_OPEN_Y_M: f64 = 0.04;

/// Finger tip lateral offset when closed, metres (DESIGN 6).
pub const FINGER_CLOSED_Y_M: f64 = 0.015;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripperState {
    Open,
    Closed,
}

/// Gripper width under which an empty Franka Hand counts as closed: half its 0.08 m stroke.
pub const GRIPPER_CLOSED_BELOW_M: f64 = 0.04;

impl GripperState {
    /// The robot's gripper as the observation shows it: closed on an object (the bridge's
    /// grasp state, libfranka's `is_grasped`), whatever its width, or narrower than
    /// [`GRIPPER_CLOSED_BELOW_M`]. The demonstrations' gripper is a person's pinch, closed or
    /// open; by width alone a hand closed on a bottle (5 cm across) read open, and the policy,
    /// shown an open hand on the lifted bottle, let go of it.
    pub fn of_robot(width_m: f64, grasped: bool) -> GripperState {
        if grasped || width_m < GRIPPER_CLOSED_BELOW_M {
            GripperState::Closed
        } else {
            GripperState::Open
        }
    }
}

/// The robot-point frame `T = T_base_ee * Tshift`.
pub fn robot_point_frame(t_base_ee: &Isometry3<f64>) -> Isometry3<f64> {
    t_base_ee * Isometry3::from_parts(Translation3::new(0.0, 0.0, TSHIFT_Z_M), Default::default())
}

/// The offsets of points 1..9 in the robot-point frame, in the reference's order.
pub fn local_points(gripper: GripperState) -> [[f64; 3]; ROBOT_POINTS - 1] {
    let f = match gripper {
        GripperState::Open => FINGER_OPEN_Y_M,
        GripperState::Closed => FINGER_CLOSED_Y_M,
    };
    [
        [0.0, f, 0.16],
        [0.0, -f, 0.16],
        [0.0, 0.0, 0.08],
        [0.0, 0.05, 0.08],
        [0.0, -0.05, 0.08],
        [0.0, 0.0, 0.04],
        [0.0, 0.05, 0.04],
        [0.0, -0.05, 0.04],
    ]
}

/// The 9 robot points in the base frame for end-effector pose `t_base_ee`. No allocation.
pub fn robot_points(t_base_ee: &Isometry3<f64>, gripper: GripperState) -> [[f64; 3]; ROBOT_POINTS] {
    let t = robot_point_frame(t_base_ee);
    let mut out = [[0.0; 3]; ROBOT_POINTS];
    let origin = t.translation.vector;
    out[0] = [origin.x, origin.y, origin.z];
    for (o, p) in out[1..].iter_mut().zip(local_points(gripper)) {
        let w = t * Point3::new(p[0], p[1], p[2]);
        *o = [w.x, w.y, w.z];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn identity_pose_gives_the_reference_offsets() {
        let pts = robot_points(&Isometry3::identity(), GripperState::Open);
        assert_eq!(pts[0], [0.0, 0.0, -0.127]);
        assert!((pts[1][1] - 0.04).abs() < 1e-15 && (pts[1][2] - (0.16 - 0.127)).abs() < 1e-15);
        let closed = robot_points(&Isometry3::identity(), GripperState::Closed);
        assert!((closed[2][1] + 0.015).abs() < 1e-15);
    }

    #[test]
    fn points_move_rigidly_with_the_pose() {
        let pose = Isometry3::new(Vector3::new(0.5, 0.1, 0.4), Vector3::new(0.2, 0.9, -0.4));
        let a = robot_points(&Isometry3::identity(), GripperState::Open);
        let b = robot_points(&pose, GripperState::Open);
        for i in 0..ROBOT_POINTS {
            for j in 0..ROBOT_POINTS {
                let da = Vector3::from(a[i]) - Vector3::from(a[j]);
                let db = Vector3::from(b[i]) - Vector3::from(b[j]);
                assert!((da.norm() - db.norm()).abs() < 1e-12);
            }
        }
    }
}
