//! The plane of a set of points: where a body's annotated points lie (a bread's top, a drawer's
//! front), used to place surface features on it and to tell what lies behind it.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// A plane through `point` with unit `normal` (either orientation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub point: Vector3<f64>,
    pub normal: Vector3<f64>,
}

impl Plane {
    /// The least-squares plane of `points` (through their centroid, normal along their least
    /// spread), or None when they do not span one (fewer than 3, or on a line).
    pub fn fit(points: &[Vector3<f64>]) -> Option<Plane> {
        if points.len() < 3 {
            return None;
        }
        let c = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
        let cov = points
            .iter()
            .map(|p| (p - c) * (p - c).transpose())
            .sum::<Matrix3<f64>>();
        let eig = SymmetricEigen::new(cov);
        let mut order = [0, 1, 2];
        order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
        // A line is no plane: the middle spread must be real.
        if eig.eigenvalues[order[1]] < 1e-8 {
            return None;
        }
        Some(Plane {
            point: c,
            normal: eig.eigenvectors.column(order[0]).normalize(),
        })
    }

    /// Signed distance of `p` from the plane, along the normal.
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(&(p - self.point))
    }

    /// Whether `p` lies more than `margin` beyond the plane as seen from `eye`: on the other
    /// side from it.
    pub fn hides_from(&self, eye: &Vector3<f64>, p: &Vector3<f64>, margin: f64) -> bool {
        let (e, d) = (self.distance(eye), self.distance(p));
        if e >= 0.0 { d < -margin } else { d > margin }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_square_tilted_in_space_gives_its_plane() {
        let n = Vector3::new(1.0, 2.0, 2.0).normalize();
        let u = n.cross(&Vector3::x()).normalize();
        let v = n.cross(&u);
        let c = Vector3::new(0.5, -0.2, 0.1);
        let pts: Vec<_> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .iter()
            .map(|&(a, b)| c + 0.03 * (a * u + b * v))
            .collect();
        let plane = Plane::fit(&pts).unwrap();
        assert!((plane.point - c).norm() < 1e-12);
        assert!(plane.normal.dot(&n).abs() > 1.0 - 1e-9);
        assert!((plane.distance(&(c + 0.01 * n)).abs() - 0.01).abs() < 1e-12);
    }

    #[test]
    fn points_on_a_line_give_none() {
        let pts: Vec<_> = (0..4)
            .map(|k| Vector3::new(f64::from(k), 0.0, 0.0))
            .collect();
        assert!(Plane::fit(&pts).is_none());
        assert!(Plane::fit(&pts[..2]).is_none());
    }

    #[test]
    fn what_is_beyond_the_plane_is_hidden_and_what_is_before_it_is_not() {
        let table = Plane {
            point: Vector3::zeros(),
            normal: -Vector3::z(),
        };
        let eye = Vector3::new(0.0, 0.0, 1.0);
        assert!(table.hides_from(&eye, &Vector3::new(0.1, 0.0, -0.01), 0.002));
        assert!(!table.hides_from(&eye, &Vector3::new(0.1, 0.0, 0.01), 0.002));
        // On the plane, within the margin: not hidden.
        assert!(!table.hides_from(&eye, &Vector3::new(0.1, 0.0, -0.001), 0.002));
    }
}
