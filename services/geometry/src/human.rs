//! Human hand to robot (DESIGN 6, the reference's `convert_pkl_human_to_robot`): from the 9 hand
//! landmarks in MediaPipe order (0 wrist, 1-4 thumb, 5-8 index finger), in 3D, base frame:
//!
//! - position: midpoint of the closest pair of (thumb IP or tip, 3 or 4) and (index DIP or tip,
//!   7 or 8);
//! - gripper closed when that pair is closer than 7 cm;
//! - orientation: `R_x(pi)` on the first frame; after, Kabsch from the first frame's 9 points to
//!   the current ones, times `R_x(pi)`;
//! - robot points from that pose and gripper state.

use nalgebra::{Isometry3, Translation3, Vector3};
use shared_types::method::ROBOT_POINTS;

use crate::backtrack::reference_reset_orientation;
use crate::rigid::{RigidError, kabsch};
use crate::robot_points::{GripperState, robot_points};

/// Hand landmarks used (MediaPipe's 0..=8).
pub const HAND_POINTS: usize = 9;

/// Thumb-index distance under which the gripper counts as closed (DESIGN 6), metres.
pub const GRIPPER_CLOSED_BELOW_M: f64 = 0.07;

const THUMB: [usize; 2] = [3, 4];
const INDEX: [usize; 2] = [7, 8];

/// The robot a hand frame stands for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandRobot {
    pub ee: Isometry3<f64>,
    pub gripper: GripperState,
    pub robot_points: [[f64; 3]; ROBOT_POINTS],
    /// The thumb-index distance the gripper state came from, metres.
    pub pinch_m: f64,
}

/// Converts hand frame `hand` given the episode's first hand frame `first`.
pub fn hand_to_robot(
    first: &[[f64; 3]; HAND_POINTS],
    hand: &[[f64; 3]; HAND_POINTS],
) -> Result<HandRobot, RigidError> {
    let h = hand.map(Vector3::from);
    let mut best = (f64::INFINITY, Vector3::zeros());
    for &i in &INDEX {
        for &t in &THUMB {
            let d = (h[i] - h[t]).norm();
            if d < best.0 {
                best = (d, (h[i] + h[t]) / 2.0);
            }
        }
    }
    let (pinch_m, position) = best;
    if !pinch_m.is_finite() {
        return Err(RigidError::NonFinite);
    }
    let base = reference_reset_orientation();
    let rotation = if first == hand {
        base
    } else {
        kabsch(&first.map(Vector3::from), &h)?.rotation * base
    };
    let ee = Isometry3::from_parts(Translation3::from(position), rotation);
    let gripper = if pinch_m < GRIPPER_CLOSED_BELOW_M {
        GripperState::Closed
    } else {
        GripperState::Open
    };
    Ok(HandRobot {
        ee,
        gripper,
        robot_points: robot_points(&ee, gripper),
        pinch_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};

    fn open_hand() -> [[f64; 3]; HAND_POINTS] {
        // Wrist, thumb 1-4, index 5-8, roughly a right hand seen from above, metres.
        [
            [0.0, 0.0, 0.0],
            [0.03, 0.02, 0.0],
            [0.05, 0.04, 0.0],
            [0.06, 0.06, 0.0],
            [0.07, 0.08, 0.0],
            [0.02, 0.09, 0.0],
            [0.02, 0.13, 0.0],
            [0.02, 0.16, 0.0],
            [0.02, 0.18, 0.0],
        ]
    }

    #[test]
    fn first_frame_points_down_and_a_pinch_closes_the_gripper() {
        let first = open_hand();
        let r = hand_to_robot(&first, &first).unwrap();
        assert_eq!(r.gripper, GripperState::Open);
        assert!(r.ee.rotation.angle_to(&reference_reset_orientation()) < 1e-12);
        // Closest pair: thumb tip (4) and index DIP (7): midpoint.
        assert!((r.ee.translation.vector - Vector3::new(0.045, 0.12, 0.0)).norm() < 1e-12);
        let mut pinch = first;
        pinch[8] = [0.065, 0.085, 0.0];
        let r = hand_to_robot(&first, &pinch).unwrap();
        assert_eq!(r.gripper, GripperState::Closed);
        assert!(r.pinch_m < 0.01);
    }

    #[test]
    fn a_rotated_hand_rotates_the_gripper_by_the_same_rotation() {
        let first = open_hand();
        let turn = Isometry3::from_parts(
            Translation3::new(0.4, 0.1, 0.2),
            UnitQuaternion::from_euler_angles(0.2, -0.4, 1.0),
        );
        let moved = first.map(|p| (turn * Point3::from(p)).coords.into());
        let r = hand_to_robot(&first, &moved).unwrap();
        let expected = turn.rotation * reference_reset_orientation();
        assert!(r.ee.rotation.angle_to(&expected) < 1e-9);
        assert_eq!(r.robot_points, robot_points(&r.ee, r.gripper));
    }
}
