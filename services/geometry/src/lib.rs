//! The geometry of the Point Policy method (DESIGN section 6), shared by the tracker, the policy
//! and the offline tools. Pure Rust on nalgebra; OpenCV appears only as the oracle of the tests.

#![forbid(unsafe_code)]

pub mod affine;
pub mod backtrack;
pub mod board;
pub mod body_pose;
pub mod calibration;
pub mod camera;
pub mod charuco;
pub mod ensemble;
pub mod file_error;
pub mod gripper;
pub mod human;
pub mod normalize;
pub mod npz;
pub mod observation;
pub mod one_view;
pub mod plane;
pub mod pose;
pub mod rigid;
pub mod robot_points;
pub mod triangulate;

pub use calibration::{Calibration, CalibrationError};
pub use camera::Camera;
pub use pose::{isometry_from_pose, pose_from_isometry};
pub use robot_points::{GripperState, robot_points};
