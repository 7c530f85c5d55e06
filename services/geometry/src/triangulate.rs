//! Triangulation of one point seen in N >= 2 calibrated views (DESIGN 6: DLT by SVD, then
//! refinement by minimising the reprojection error).
//!
//! 1. Each pixel is undistorted to normalised image coordinates ([`Camera::undistort`]).
//! 2. DLT: the null vector (smallest right singular vector) of the stacked `x P3 - P1`,
//!    `y P3 - P2` rows, `P = [R | t]`.
//! 3. Levenberg-Marquardt on the 3D point, minimising the pixel reprojection error through the
//!    full model (distortion included), with the analytic Jacobian.
//!
//! A point behind a camera, or seen along nearly parallel rays (its depth is then unknowable),
//! is an error, never a number. Allocation-free.

use nalgebra::{Matrix3, Matrix4, Vector2, Vector3, Vector4};

use crate::camera::Camera;

/// Most views of one point.
pub const MAX_VIEWS: usize = 4;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangulationSettings {
    /// Rays closer than this to parallel (largest angle between any two) are refused.
    pub min_ray_angle_rad: f64,
    pub max_iterations: usize,
}

impl Default for TriangulationSettings {
    fn default() -> Self {
        // 1 degree: with a 1 px error at 600 px focal length, depth error grows past 10% below it
        // at 1 m.
        TriangulationSettings {
            min_ray_angle_rad: 1f64.to_radians(),
            max_iterations: 15,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TriangulationError {
    #[error("{0} views: at least 2 are needed")]
    TooFewViews(usize),
    #[error("{0} views: at most {MAX_VIEWS} are supported")]
    TooManyViews(usize),
    #[error("a pixel is not finite")]
    NonFinite,
    #[error("the point lies behind camera {view}")]
    BehindCamera { view: usize },
    #[error("the rays are nearly parallel ({angle_deg:.3} deg apart)")]
    NearParallelRays { angle_deg: f64 },
}

/// A triangulated point and how well it explains its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangulated {
    pub point: Vector3<f64>,
    /// Reprojection error per view, pixels (first `views` entries used).
    pub reprojection_px: [f64; MAX_VIEWS],
    pub views: usize,
}

impl Triangulated {
    pub fn mean_reprojection_px(&self) -> f64 {
        self.reprojection_px[..self.views].iter().sum::<f64>() / self.views as f64
    }

    pub fn max_reprojection_px(&self) -> f64 {
        self.reprojection_px[..self.views]
            .iter()
            .fold(0.0, |a, b| a.max(*b))
    }
}

fn check_views(cameras: &[&Camera], pixels: &[Vector2<f64>]) -> Result<usize, TriangulationError> {
    let n = cameras.len().min(pixels.len());
    if n < 2 {
        return Err(TriangulationError::TooFewViews(n));
    }
    if n > MAX_VIEWS {
        return Err(TriangulationError::TooManyViews(n));
    }
    if pixels[..n]
        .iter()
        .any(|p| !p.x.is_finite() || !p.y.is_finite())
    {
        return Err(TriangulationError::NonFinite);
    }
    Ok(n)
}

/// The linear (DLT) estimate from undistorted normalised coordinates.
pub fn triangulate_dlt(
    cameras: &[&Camera],
    pixels: &[Vector2<f64>],
) -> Result<Vector3<f64>, TriangulationError> {
    let n = check_views(cameras, pixels)?;
    // The DLT rows `x P3 - P1`, `y P3 - P2`, gathered as the 4x4 normal matrix `A^T A`: its
    // eigenvectors are the right singular vectors of A, so the one of the smallest eigenvalue
    // is the SVD's null vector, at a fraction of the cost of an SVD of the 2N x 4 matrix.
    let mut ata = Matrix4::zeros();
    for i in 0..n {
        let xn = cameras[i].undistort(&pixels[i]);
        let rt = cameras[i].base_to_camera.to_homogeneous();
        let r1 = xn.x * rt.row(2) - rt.row(0);
        let r2 = xn.y * rt.row(2) - rt.row(1);
        ata += r1.transpose() * r1 + r2.transpose() * r2;
    }
    let eig = ata.symmetric_eigen();
    let imin = (0..4)
        .min_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]))
        .expect("4 values");
    let h: Vector4<f64> = eig.eigenvectors.column(imin).into_owned();
    if h.w.abs() < 1e-300 {
        return Err(TriangulationError::NearParallelRays { angle_deg: 0.0 });
    }
    Ok(Vector3::new(h.x / h.w, h.y / h.w, h.z / h.w))
}

/// Sum of squared pixel residuals of `x`, or `None` if `x` is behind a camera.
fn cost(cameras: &[&Camera], pixels: &[Vector2<f64>], x: &Vector3<f64>) -> Option<f64> {
    let mut c = 0.0;
    for (cam, px) in cameras.iter().zip(pixels) {
        let pc = cam.to_camera(x);
        if pc.z <= 0.0 {
            return None;
        }
        c += (cam.project_camera_point(&pc).pixel - px).norm_squared();
    }
    Some(c)
}

/// Levenberg-Marquardt refinement of `x0` on the pixel reprojection error.
pub fn refine(
    cameras: &[&Camera],
    pixels: &[Vector2<f64>],
    x0: Vector3<f64>,
    max_iterations: usize,
) -> Vector3<f64> {
    let n = cameras.len().min(pixels.len());
    let (cameras, pixels) = (&cameras[..n], &pixels[..n]);
    let mut x = x0;
    let Some(mut current) = cost(cameras, pixels, &x) else {
        return x;
    };
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for (cam, px) in cameras.iter().zip(pixels) {
            let pc = cam.to_camera(&x);
            let p = cam.project_camera_point(&pc);
            let j = p.d_pixel_d_camera_point
                * cam.base_to_camera.rotation.to_rotation_matrix().matrix();
            let r = p.pixel - px;
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut damped = jtj;
            for d in 0..3 {
                damped[(d, d)] *= 1.0 + lambda;
            }
            let Some(step) = damped.lu().solve(&(-jtr)) else {
                break;
            };
            let candidate = x + step;
            match cost(cameras, pixels, &candidate) {
                Some(c) if c < current => {
                    x = candidate;
                    // Converged: the step is under a nanometre or the cost barely moves.
                    let converged = step.norm() < 1e-9 || current - c < 1e-10 * current;
                    current = c;
                    lambda = (lambda * 0.3).max(1e-9);
                    improved = !converged;
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        if !improved {
            break;
        }
    }
    x
}

/// Pixel reprojection error of `x` in each view.
pub fn reprojection_errors(
    cameras: &[&Camera],
    pixels: &[Vector2<f64>],
    x: &Vector3<f64>,
) -> [f64; MAX_VIEWS] {
    let mut e = [f64::INFINITY; MAX_VIEWS];
    for (i, (cam, px)) in cameras.iter().zip(pixels).take(MAX_VIEWS).enumerate() {
        let pc = cam.to_camera(x);
        if pc.z > 0.0 {
            e[i] = (cam.project_camera_point(&pc).pixel - px).norm();
        }
    }
    e
}

/// The largest angle between the rays from the camera centres to `x`.
pub fn max_ray_angle(cameras: &[&Camera], x: &Vector3<f64>) -> f64 {
    let mut best: f64 = 0.0;
    for i in 0..cameras.len() {
        for j in i + 1..cameras.len() {
            let a = x - cameras[i].centre();
            let b = x - cameras[j].centre();
            best = best.max(a.angle(&b));
        }
    }
    best
}

/// DLT, checks, refinement, checks again, errors per view.
pub fn triangulate(
    cameras: &[&Camera],
    pixels: &[Vector2<f64>],
    settings: &TriangulationSettings,
) -> Result<Triangulated, TriangulationError> {
    let n = check_views(cameras, pixels)?;
    let (cameras, pixels) = (&cameras[..n], &pixels[..n]);
    let x0 = triangulate_dlt(cameras, pixels)?;
    let check = |x: &Vector3<f64>| {
        if let Some(view) = cameras.iter().position(|c| c.to_camera(x).z <= 0.0) {
            return Err(TriangulationError::BehindCamera { view });
        }
        let angle = max_ray_angle(cameras, x);
        if angle < settings.min_ray_angle_rad {
            return Err(TriangulationError::NearParallelRays {
                angle_deg: angle.to_degrees(),
            });
        }
        Ok(())
    };
    check(&x0)?;
    let x = refine(cameras, pixels, x0, settings.max_iterations);
    check(&x)?;
    Ok(Triangulated {
        point: x,
        reprojection_px: reprojection_errors(cameras, pixels, &x),
        views: n,
    })
}

#[cfg(test)]
mod tests;
