//! Another instance of an object's kind as an affine image of the annotated one: longer,
//! flatter, wider along each of its own axes, as well as moved and turned. The map is fitted to
//! the points both have (least squares) and then gives every point of the instance, the ones
//! not measured on it as well. Points that lie in a plane (a drawer front, a loaf's top, a
//! plate's rim) fix the map only within their plane, so there it is fitted as a map of the
//! plane's two coordinates (9 numbers); points that span space fix a full 3D map (12).

use nalgebra::{DMatrix, Matrix3, SymmetricEigen, Vector3};

/// A set is planar when it spreads less than this across its plane (m): well under the size of
/// any body's thinnest side, well over the noise of triangulated points.
pub const PLANAR_WITHIN_M: f64 = 0.004;

/// An affine map of a reference shape onto an instance: `x -> origin + linear * (x - centre)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeMap {
    centre: Vector3<f64>,
    origin: Vector3<f64>,
    linear: Matrix3<f64>,
}

impl ShapeMap {
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.origin + self.linear * (p - self.centre)
    }
}

/// The least-squares affine map of `from` (the reference shape's points) onto `to` (the same
/// points measured on the instance). None with fewer than 3 pairs, for points in a row, or for
/// a spatial set of fewer than 4.
pub fn fit_shape_map(from: &[Vector3<f64>], to: &[Vector3<f64>]) -> Option<ShapeMap> {
    let n = from.len();
    if n < 3 || to.len() != n {
        return None;
    }
    let centre = from.iter().sum::<Vector3<f64>>() / n as f64;
    let cov = from
        .iter()
        .map(|p| (p - centre) * (p - centre).transpose())
        .sum::<Matrix3<f64>>()
        / n as f64;
    let eig = SymmetricEigen::new(cov);
    let mut order = [0, 1, 2];
    order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let axis = |k: usize| eig.eigenvectors.column(order[k]).into_owned();
    let spread = |k: usize| eig.eigenvalues[order[k]].max(0.0).sqrt();
    // In a row: the middle spread is no spread.
    if spread(1) < PLANAR_WITHIN_M {
        return None;
    }
    let planar = spread(2) < PLANAR_WITHIN_M;
    if !planar && n < 4 {
        return None;
    }
    let dims = if planar { 2 } else { 3 };
    // Rows: [1, coordinates along the reference's own axes]; one solve for x, y and z.
    let design = DMatrix::from_fn(n, dims + 1, |i, k| {
        if k == 0 {
            1.0
        } else {
            axis(k - 1).dot(&(from[i] - centre))
        }
    });
    let targets = DMatrix::from_fn(n, 3, |i, k| to[i][k]);
    let solution = design.svd(true, true).solve(&targets, 1e-12).ok()?;
    let origin = Vector3::new(solution[(0, 0)], solution[(0, 1)], solution[(0, 2)]);
    // linear = sum over axes of (image of the axis) * axis^T; across a plane the normal maps
    // to nothing measured, so it keeps the direction and scale the in-plane axes give it.
    let image = |k: usize| {
        Vector3::new(
            solution[(k + 1, 0)],
            solution[(k + 1, 1)],
            solution[(k + 1, 2)],
        )
    };
    let mut linear = Matrix3::zeros();
    for k in 0..dims {
        linear += image(k) * axis(k).transpose();
    }
    if planar {
        let (a, b) = (image(0), image(1));
        let scale = (a.norm() * b.norm()).sqrt();
        linear += a.cross(&b).normalize() * scale * axis(2).transpose();
    }
    linear.iter().all(|v| v.is_finite()).then_some(ShapeMap {
        centre,
        origin,
        linear,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn front() -> Vec<Vector3<f64>> {
        [
            [0.1, 0.06],
            [-0.1, 0.06],
            [0.1, -0.06],
            [-0.1, -0.06],
            [0.1, 0.0],
            [-0.1, 0.0],
        ]
        .iter()
        .map(|p| Vector3::new(0.0, p[0], p[1]))
        .collect()
    }

    #[test]
    fn a_wider_flatter_front_turned_and_moved_is_recovered_from_noisy_points() {
        let r = Rotation3::from_euler_angles(0.2, -0.4, 1.1);
        let t = Vector3::new(0.6, -0.1, 0.2);
        // 30 % wider, 20 % flatter.
        let instance = |p: &Vector3<f64>| r * Vector3::new(p.x, 1.3 * p.y, 0.8 * p.z) + t;
        let truth: Vec<_> = front().iter().map(instance).collect();
        // Measured a few millimetres off, as triangulated points are.
        let noise = [0.003, -0.002, 0.001, 0.002, -0.003, -0.001];
        let measured: Vec<_> = truth
            .iter()
            .zip(noise)
            .map(|(p, e)| p + Vector3::new(e, -e, 0.5 * e))
            .collect();
        let map = fit_shape_map(&front(), &measured).expect("a map");
        let worst_measured = truth
            .iter()
            .zip(&measured)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        let worst_fitted = front()
            .iter()
            .zip(&truth)
            .map(|(p, q)| (map.apply(p) - q).norm())
            .fold(0.0, f64::max);
        assert!(
            worst_fitted < 0.6 * worst_measured,
            "the fit {worst_fitted} m against the points {worst_measured} m"
        );
        // A point the fit never saw, the front's centre, lands where it belongs.
        let centre = Vector3::zeros();
        assert!((map.apply(&centre) - instance(&centre)).norm() < 0.003);
    }

    #[test]
    fn a_bottle_stretched_in_space_is_recovered_exactly() {
        let from: Vec<_> = [
            [0.02, -0.03, -0.05],
            [-0.02, -0.03, -0.05],
            [0.02, -0.03, 0.05],
            [-0.02, -0.03, 0.05],
            [0.0, -0.04, 0.0],
        ]
        .iter()
        .map(|p| Vector3::from(*p))
        .collect();
        let m = Matrix3::new(1.2, 0.1, 0.0, 0.0, 0.9, 0.2, 0.1, 0.0, 1.4);
        let to: Vec<_> = from
            .iter()
            .map(|p| m * p + Vector3::new(0.5, 0.0, 0.1))
            .collect();
        let map = fit_shape_map(&from, &to).unwrap();
        let p = Vector3::new(0.01, 0.02, -0.03);
        assert!((map.apply(&p) - (m * p + Vector3::new(0.5, 0.0, 0.1))).norm() < 1e-9);
    }

    #[test]
    fn points_in_a_row_or_too_few_fix_no_map() {
        let row: Vec<_> = (0..4)
            .map(|k| Vector3::new(0.0, 0.05 * k as f64, 0.0))
            .collect();
        assert_eq!(fit_shape_map(&row, &row), None);
        assert_eq!(fit_shape_map(&front()[..2], &front()[..2]), None);
    }
}
