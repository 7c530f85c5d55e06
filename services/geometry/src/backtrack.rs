//! Predicted robot points back to an end-effector pose, as the reference's `point2action` does
//! (DESIGN 6): position = predicted point 0; rotation = Kabsch from the robot points at reset to
//! the predicted points, times the reset orientation (the reference's `R_x(pi)`: its reset pose
//! points the gripper down); `T_ee = T_target * inv(Tshift)`.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use shared_types::method::ROBOT_POINTS;

use crate::rigid::{RigidError, kabsch};
use crate::robot_points::{GripperState, TSHIFT_Z_M, robot_points};

/// The reference's reset orientation: `R.from_rotvec([pi, 0, 0])`.
pub fn reference_reset_orientation() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI)
}

pub struct BackTracker {
    reset_points: [Vector3<f64>; ROBOT_POINTS],
    reset_orientation: UnitQuaternion<f64>,
}

impl BackTracker {
    /// From the robot points at reset and the orientation the gripper had then.
    pub fn new(
        reset_points: &[[f64; 3]; ROBOT_POINTS],
        reset_orientation: UnitQuaternion<f64>,
    ) -> Self {
        BackTracker {
            reset_points: reset_points.map(Vector3::from),
            reset_orientation,
        }
    }

    /// As the reference: the reset pose `reset_ee` (which must point down, `R_x(pi)`, for its
    /// formula to hold) with the gripper open.
    pub fn from_reset_pose(reset_ee: &Isometry3<f64>) -> Self {
        BackTracker::new(
            &robot_points(reset_ee, GripperState::Open),
            reset_ee.rotation,
        )
    }

    /// The end-effector pose of the predicted points. Allocation-free.
    pub fn pose(&self, predicted: &[[f64; 3]; ROBOT_POINTS]) -> Result<Isometry3<f64>, RigidError> {
        let predicted = predicted.map(Vector3::from);
        let delta = kabsch(&self.reset_points, &predicted)?;
        let rotation = delta.rotation * self.reset_orientation;
        let t_target = Isometry3::from_parts(Translation3::from(predicted[0]), rotation);
        let inv_tshift = Isometry3::translation(0.0, 0.0, -TSHIFT_Z_M);
        Ok(t_target * inv_tshift)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn pose_to_points_and_back_returns_the_pose_for_1000_poses_and_both_gripper_states() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(21);
        let reset = Isometry3::from_parts(
            Translation3::new(0.45, 0.0, 0.4),
            reference_reset_orientation(),
        );
        let tracker = BackTracker::from_reset_pose(&reset);
        for i in 0..1000 {
            let q = nalgebra::Quaternion::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            );
            let pose = Isometry3::from_parts(
                Translation3::new(
                    rng.random_range(0.2..0.8),
                    rng.random_range(-0.4..0.4),
                    rng.random_range(0.0..0.6),
                ),
                UnitQuaternion::from_quaternion(q),
            );
            let gripper = if i % 2 == 0 {
                GripperState::Open
            } else {
                GripperState::Closed
            };
            let back = tracker.pose(&robot_points(&pose, gripper)).unwrap();
            assert!(
                (back.translation.vector - pose.translation.vector).norm() < 1e-9,
                "position {i}"
            );
            assert!(
                back.rotation.angle_to(&pose.rotation) < 1e-9,
                "rotation {i}"
            );
        }
    }

    #[test]
    fn matches_the_reference_formula_for_its_reset_pose() {
        // With the reference's reset orientation, the reset points give back the reset pose.
        let reset = Isometry3::from_parts(
            Translation3::new(0.5, 0.1, 0.3),
            reference_reset_orientation(),
        );
        let t = BackTracker::new(
            &robot_points(&reset, GripperState::Open),
            reference_reset_orientation(),
        );
        let back = t.pose(&robot_points(&reset, GripperState::Open)).unwrap();
        assert!((back.translation.vector - reset.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&reset.rotation) < 1e-12);
    }
}
