//! The pose of a rigid body from its points' pixels in any of the calibrated views: the
//! transform `T` (model frame -> base frame) minimising the reprojection error
//! `Σ ρ(|π_v(T m_i) - u_i|)` over every observation, by Gauss-Newton on SE(3) with Huber weights.
//!
//! Triangulation needs a point in both views; this does not: a body whose points one view has
//! lost behind a hand is still placed by the other view (a perspective-n-point problem with a
//! known shape), and a body seen in both uses every pixel. It starts from a pose close to the
//! answer (the body's last pose, or a triangulated fit), as a tracker always has one.

use nalgebra::{
    Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector2, Vector3, Vector6,
};

use crate::camera::Camera;

/// One pixel of one model point in one view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub view: usize,
    /// The point in the body's model frame.
    pub model: Vector3<f64>,
    pub pixel: Vector2<f64>,
}

/// Residuals beyond this (pixels) are weighted down linearly (Huber).
const HUBER_PX: f64 = 1.0;

/// The reprojection error of `obs` under `pose`, pixels (infinite behind the camera).
pub fn reprojection_px(cameras: &[&Camera], obs: &Observation, pose: &Isometry3<f64>) -> f64 {
    let p = pose * Point3::from(obs.model);
    match cameras[obs.view].project(&p.coords) {
        Some(px) => (px - obs.pixel).norm(),
        None => f64::INFINITY,
    }
}

/// A pull towards a pose the body is expected near (its last one), for the directions the
/// pixels leave free: one view alone hardly tells how far along its line of sight a small
/// body is. The weights are the pixels of residual that a metre of displacement and a radian
/// of rotation count as.
#[derive(Debug, Clone, Copy)]
pub struct Prior {
    pub pose: Isometry3<f64>,
    pub translation_weight: f64,
    pub rotation_weight: f64,
}

/// Refines `initial` on `observations` (`iterations` Gauss-Newton steps, stopping early once a
/// step is below a micrometre and a microradian). `None` when the observations do not fix a pose
/// (fewer than 3, or a singular system: all points on one line of sight) or a point falls
/// behind a camera. Allocation-free.
pub fn refine_body_pose(
    cameras: &[&Camera],
    observations: &[Observation],
    initial: &Isometry3<f64>,
    prior: Option<&Prior>,
    iterations: usize,
) -> Option<Isometry3<f64>> {
    if observations.len() < 3 {
        return None;
    }
    let mut pose = *initial;
    for _ in 0..iterations {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        for o in observations {
            let cam = cameras[o.view];
            let p = (pose * Point3::from(o.model)).coords;
            let pc = cam.to_camera(&p);
            if pc.z <= 1e-6 {
                return None;
            }
            let proj = cam.project_camera_point(&pc);
            let r = proj.pixel - o.pixel;
            // A left perturbation of the pose, p' = p + ω × p + v: dp = [-[p]x | I] (ω, v).
            let rot = cam.base_to_camera.rotation.to_rotation_matrix();
            let j_p = proj.d_pixel_d_camera_point * rot.matrix();
            let skew = p.cross_matrix();
            let j_w = -(j_p * skew);
            let mut j = nalgebra::Matrix2x6::<f64>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&j_w);
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&j_p);
            let n = r.norm();
            let w = if n <= HUBER_PX { 1.0 } else { HUBER_PX / n };
            h += w * j.transpose() * j;
            g += w * j.transpose() * r;
        }
        if let Some(p) = prior {
            // The departure from the prior as a left perturbation: pose = exp(d) prior.
            let d = pose * p.pose.inverse();
            let (wr, wt) = (p.rotation_weight.powi(2), p.translation_weight.powi(2));
            let mut r = Vector6::zeros();
            r.fixed_rows_mut::<3>(0)
                .copy_from(&(d.rotation.scaled_axis() * wr));
            r.fixed_rows_mut::<3>(3)
                .copy_from(&(d.translation.vector * wt));
            let diag = Vector6::new(wr, wr, wr, wt, wt, wt);
            h += Matrix6::from_diagonal(&diag);
            g += r;
        }
        let step = h.cholesky()?.solve(&(-g));
        let (w, v) = (
            step.fixed_rows::<3>(0).into_owned(),
            step.fixed_rows::<3>(3).into_owned(),
        );
        let dr = UnitQuaternion::from_scaled_axis(w);
        // p' = dr p + v, applied to pose = (R, t): R' = dr R, t' = dr t + v.
        pose = Isometry3::from_parts(
            Translation3::from(dr * pose.translation.vector + v),
            dr * pose.rotation,
        );
        if w.norm() < 1e-6 && v.norm() < 1e-6 {
            break;
        }
    }
    Some(pose)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn cameras() -> [Camera; 2] {
        let k = Matrix3::new(580.0, 0.0, 320.0, 0.0, 580.0, 240.0, 0.0, 0.0, 1.0);
        let dist = [0.05, -0.02, 0.001, -0.001, 0.0];
        let target = Vector3::new(0.58, 0.0, 0.05);
        [
            Camera::looking_at(
                "a",
                [640, 480],
                k,
                dist,
                Vector3::new(0.12, 0.75, 0.7),
                target,
                Vector3::z(),
            ),
            Camera::looking_at(
                "b",
                [640, 480],
                k,
                dist,
                Vector3::new(0.12, -0.75, 0.7),
                target,
                Vector3::z(),
            ),
        ]
    }

    fn model() -> Vec<Vector3<f64>> {
        // A drawer front: six points on a 20 x 10 cm plane.
        vec![
            Vector3::new(0.0, -0.1, 0.05),
            Vector3::new(0.0, 0.1, 0.05),
            Vector3::new(0.0, -0.1, -0.05),
            Vector3::new(0.0, 0.1, -0.05),
            Vector3::new(0.0, -0.1, 0.0),
            Vector3::new(0.0, 0.1, 0.0),
        ]
    }

    fn truth() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.6, 0.05, 0.1),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.4),
        )
    }

    fn observe(cams: &[Camera; 2], views: &[usize]) -> Vec<Observation> {
        let mut obs = Vec::new();
        for &v in views {
            for m in model() {
                let px = cams[v]
                    .project(&(truth() * Point3::from(m)).coords)
                    .unwrap();
                obs.push(Observation {
                    view: v,
                    model: m,
                    pixel: px,
                });
            }
        }
        obs
    }

    fn error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        let d = a.inverse() * b;
        (d.translation.vector.norm(), d.rotation.angle())
    }

    #[test]
    fn a_body_seen_in_one_view_only_is_placed_from_a_pose_3_cm_and_10_degrees_off() {
        let cams = cameras();
        let refs = [&cams[0], &cams[1]];
        let start = Isometry3::from_parts(
            Translation3::new(0.62, 0.03, 0.11),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.55),
        );
        for view in 0..2 {
            let obs = observe(&cams, &[view]);
            let pose = refine_body_pose(&refs, &obs, &start, None, 30).unwrap();
            let (dt, dr) = error(&pose, &truth());
            assert!(dt < 1e-6 && dr < 1e-6, "view {view}: {dt} m, {dr} rad off");
        }
    }

    #[test]
    fn an_outlier_pixel_moves_a_two_view_fit_less_than_a_millimetre() {
        let cams = cameras();
        let refs = [&cams[0], &cams[1]];
        let mut obs = observe(&cams, &[0, 1]);
        obs[2].pixel += Vector2::new(25.0, -10.0);
        let pose = refine_body_pose(&refs, &obs, &truth(), None, 30).unwrap();
        let (dt, _) = error(&pose, &truth());
        assert!(dt < 1e-3, "{dt} m off");
        assert!(
            reprojection_px(&refs, &obs[2], &pose) > 20.0,
            "the outlier stands out"
        );
        assert!(reprojection_px(&refs, &obs[3], &pose) < 0.5);
    }

    #[test]
    fn two_observations_fix_no_pose() {
        let cams = cameras();
        let refs = [&cams[0], &cams[1]];
        let obs = observe(&cams, &[0]);
        assert!(refine_body_pose(&refs, &obs[..2], &truth(), None, 10).is_none());
    }
}
