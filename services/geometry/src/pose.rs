//! Conversions between the wire [`Pose`] (position + `[x, y, z, w]` quaternion) and nalgebra.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use shared_types::Pose;

/// The isometry of a wire pose; the quaternion is normalised (a wire pose may drift from unit).
pub fn isometry_from_pose(p: &Pose) -> Isometry3<f64> {
    let [x, y, z, w] = p.orientation_xyzw;
    let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    Isometry3::from_parts(
        Translation3::new(p.position_m[0], p.position_m[1], p.position_m[2]),
        q,
    )
}

pub fn pose_from_isometry(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords; // nalgebra stores [i, j, k, w]
    Pose {
        position_m: [t.x, t.y, t.z],
        orientation_xyzw: [q[0], q[1], q[2], q[3]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn wire_pose_round_trips_through_nalgebra() {
        let iso = Isometry3::new(Vector3::new(0.4, -0.1, 0.3), Vector3::new(0.3, -1.2, 2.0));
        let back = isometry_from_pose(&pose_from_isometry(&iso));
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
    }
}
