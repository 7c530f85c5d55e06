//! Rigid (and similarity) transforms between corresponding point sets: Kabsch, and Umeyama's
//! least-squares similarity (Umeyama 1991), both with the reflection fix: a best fit that
//! would mirror the set is turned into the best proper rotation by flipping the sign of the
//! smallest singular direction. Allocation-free: the sets are slices, the work is 3x3.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Relative size, against the largest, under which a singular value of the centred
/// cross-covariance counts as zero.
pub const DEGENERATE_REL: f64 = 1e-9;

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RigidError {
    #[error("the two point sets differ in size ({0} and {1})")]
    SizeMismatch(usize, usize),
    #[error("at least 3 points are needed, found {0}")]
    TooFewPoints(usize),
    #[error("the points are collinear or coincident: no unique rotation")]
    Degenerate,
    #[error("a point is not finite")]
    NonFinite,
}

/// A similarity `b = s R a + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
    pub scale: f64,
}

impl Similarity {
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * p) + self.translation
    }

    /// Its rotation and translation (a rigid fit's scale is 1).
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.translation),
            UnitQuaternion::from_rotation_matrix(&self.rotation),
        )
    }
}

/// A triple proposes a fit only where its triangle is this far from a line (the sine of its
/// angle at the first point): about 6 degrees.
const MIN_SPREAD: f64 = 0.1;

/// The fit (rigid, or a similarity `with_scale`) that the most pairs `from[k] -> to[k]` agree
/// with to `tolerance`: every triple of pairs whose `from` points span a triangle proposes one
/// (three in a row leave the rotation about their line free, and would place the rest of the
/// body anywhere around it), the first with the most votes wins,
/// and it is fitted again on the pairs that agree with it, which `agree` marks. None unless
/// three agree: then no one can tell the right pairs from the wrong ones. Allocation-free for
/// up to `N` pairs (a tracker's bodies, every frame).
pub fn consensus_fit<const N: usize>(
    from: &[Vector3<f64>],
    to: &[Vector3<f64>],
    tolerance: f64,
    with_scale: bool,
    agree: &mut [bool],
) -> Option<Similarity> {
    let n = from.len();
    assert!(n <= N && to.len() == n && agree.len() == n);
    let agrees = |s: &Similarity, k: usize| s.apply(&from[k]).metric_distance(&to[k]) <= tolerance;
    let mut best: Option<(usize, Similarity)> = None;
    for a in 0..n {
        for b in a + 1..n {
            for c in b + 1..n {
                let (ab, ac) = (from[b] - from[a], from[c] - from[a]);
                if ab.cross(&ac).norm() < MIN_SPREAD * ab.norm() * ac.norm() {
                    continue;
                }
                let Ok(s) = umeyama(
                    &[from[a], from[b], from[c]],
                    &[to[a], to[b], to[c]],
                    with_scale,
                ) else {
                    continue;
                };
                let votes = (0..n).filter(|&k| agrees(&s, k)).count();
                if best.as_ref().is_none_or(|(v, _)| votes > *v) {
                    best = Some((votes, s));
                }
            }
        }
    }
    let (votes, s) = best?;
    if votes < 3 {
        return None;
    }
    let (mut f, mut t) = ([Vector3::zeros(); N], [Vector3::zeros(); N]);
    let mut m = 0;
    for k in 0..n {
        agree[k] = agrees(&s, k);
        if agree[k] {
            (f[m], t[m]) = (from[k], to[k]);
            m += 1;
        }
    }
    umeyama(&f[..m], &t[..m], with_scale).ok()
}

struct Centred {
    mean_a: Vector3<f64>,
    mean_b: Vector3<f64>,
    /// Σ (b - mean_b)(a - mean_a)^T / n
    cov: Matrix3<f64>,
    var_a: f64,
}

fn centre(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Result<Centred, RigidError> {
    if a.len() != b.len() {
        return Err(RigidError::SizeMismatch(a.len(), b.len()));
    }
    if a.len() < 3 {
        return Err(RigidError::TooFewPoints(a.len()));
    }
    if a.iter().chain(b).any(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(RigidError::NonFinite);
    }
    let n = a.len() as f64;
    let mean_a = a.iter().sum::<Vector3<f64>>() / n;
    let mean_b = b.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_a = 0.0;
    for (pa, pb) in a.iter().zip(b) {
        let (da, db) = (pa - mean_a, pb - mean_b);
        cov += db * da.transpose();
        var_a += da.norm_squared();
    }
    Ok(Centred {
        mean_a,
        mean_b,
        cov: cov / n,
        var_a: var_a / n,
    })
}

/// The rotation maximising `tr(R^T cov)`, with the reflection fix, and the trace term `tr(D S)`.
fn best_rotation(cov: &Matrix3<f64>) -> Result<(Rotation3<f64>, f64), RigidError> {
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u.expect("u requested"), svd.v_t.expect("v_t requested"));
    let s = svd.singular_values;
    // nalgebra does not sort singular values: find the smallest and the largest.
    let (mut imin, mut imax) = (0, 0);
    for i in 1..3 {
        if s[i] < s[imin] {
            imin = i;
        }
        if s[i] > s[imax] {
            imax = i;
        }
    }
    let middle = 3 - imin - imax;
    // Rank < 2 (collinear or coincident points): the rotation about the line is free.
    if s[imax] <= 0.0 || s[middle] <= DEGENERATE_REL * s[imax] {
        return Err(RigidError::Degenerate);
    }
    let mut d = Vector3::new(1.0, 1.0, 1.0);
    if (u * v_t).determinant() < 0.0 {
        d[imin] = -1.0;
    }
    let r = u * Matrix3::from_diagonal(&d) * v_t;
    let trace = s.dot(&d);
    Ok((Rotation3::from_matrix_unchecked(r), trace))
}

/// The rigid transform `T` minimising `Σ |T a_i - b_i|²` (Kabsch).
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Result<Isometry3<f64>, RigidError> {
    let c = centre(a, b)?;
    let (r, _) = best_rotation(&c.cov)?;
    let t = c.mean_b - r * c.mean_a;
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// The similarity minimising `Σ |s R a_i + t - b_i|²` (Umeyama); `with_scale = false` is Kabsch.
pub fn umeyama(
    a: &[Vector3<f64>],
    b: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Similarity, RigidError> {
    let c = centre(a, b)?;
    let (r, trace) = best_rotation(&c.cov)?;
    let scale = if with_scale { trace / c.var_a } else { 1.0 };
    let translation = c.mean_b - scale * (r * c.mean_a);
    Ok(Similarity {
        rotation: r,
        translation,
        scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_set(rng: &mut impl Rng, n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                )
            })
            .collect()
    }

    fn random_rotation(rng: &mut impl Rng) -> UnitQuaternion<f64> {
        let q = nalgebra::Quaternion::new(
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
            rng.random::<f64>() - 0.5,
        );
        UnitQuaternion::from_quaternion(q)
    }

    #[test]
    fn recovers_1000_random_rigid_transforms_to_1e9() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for _ in 0..1000 {
            let truth = Isometry3::from_parts(
                Translation3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                ),
                random_rotation(&mut rng),
            );
            let n = rng.random_range(3..20);
            let a = random_set(&mut rng, n);
            let b: Vec<_> = a
                .iter()
                .map(|p| (truth * nalgebra::Point3::from(*p)).coords)
                .collect();
            let got = kabsch(&a, &b).unwrap();
            assert!(got.rotation.angle_to(&truth.rotation) < 1e-9);
            assert!((got.translation.vector - truth.translation.vector).norm() < 1e-9);
        }
    }

    #[test]
    fn planar_sets_and_reflections_give_proper_rotations() {
        // A planar set (like the robot points, all at local x = 0) still determines the rotation.
        let a: Vec<_> = [
            [0.0, 0.0, 0.0],
            [0.0, 0.1, 0.0],
            [0.0, 0.0, 0.2],
            [0.0, -0.1, 0.3],
        ]
        .iter()
        .map(|p| Vector3::from(*p))
        .collect();
        let r = UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0);
        let b: Vec<_> = a.iter().map(|p| r * p).collect();
        let got = kabsch(&a, &b).unwrap();
        assert!(got.rotation.angle_to(&r) < 1e-12);
        // A mirrored target: the answer is still a rotation (det +1), never a reflection.
        let mirrored: Vec<_> = random_set(&mut rand::rngs::StdRng::seed_from_u64(1), 8);
        let m: Vec<_> = mirrored
            .iter()
            .map(|p| Vector3::new(-p.x, p.y, p.z))
            .collect();
        let got = kabsch(&mirrored, &m).unwrap();
        assert!((got.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_consensus_fit_ignores_the_pairs_that_disagree() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let from = random_set(&mut rng, 8);
        let truth = Similarity {
            rotation: random_rotation(&mut rng).to_rotation_matrix(),
            translation: Vector3::new(0.3, -0.1, 0.2),
            scale: 1.2,
        };
        let mut to: Vec<_> = from.iter().map(|p| truth.apply(p)).collect();
        // Two points misplaced by 5 cm: a least-squares fit of all would be pulled off.
        to[2].x += 0.05;
        to[6].z -= 0.05;
        let mut agree = [false; 8];
        let s = consensus_fit::<8>(&from, &to, 0.005, true, &mut agree).unwrap();
        assert_eq!(agree, [true, true, false, true, true, true, false, true]);
        assert!((s.scale - 1.2).abs() < 1e-9, "{}", s.scale);
        assert!(s.apply(&from[2]).metric_distance(&truth.apply(&from[2])) < 1e-9);
        // Rigid, the scale cannot be explained: fewer than three pairs agree with any fit.
        assert!(consensus_fit::<8>(&from, &to, 0.005, false, &mut agree).is_none());
        // Nor with two pairs only.
        assert!(consensus_fit::<8>(&from[..2], &to[..2], 0.005, true, &mut agree[..2]).is_none());
    }

    #[test]
    fn three_points_in_a_row_fix_no_fit() {
        // A drawer front's left column agrees, its right column was placed wide of it: the
        // column alone would turn the front any way about its line.
        let from: Vec<_> = [
            [0.0, 0.1, 0.06],
            [0.0, 0.1, 0.0],
            [0.0, 0.1, -0.06],
            [0.0, -0.1, 0.0],
        ]
        .iter()
        .map(|p| Vector3::from(*p))
        .collect();
        let mut to = from.clone();
        to[3].y -= 0.04;
        let mut agree = [false; 4];
        assert!(consensus_fit::<4>(&from, &to, 0.005, true, &mut agree).is_none());
        // With the fourth point where it belongs, the fit is found.
        to[3] = from[3];
        assert!(consensus_fit::<4>(&from, &to, 0.005, true, &mut agree).is_some());
        assert_eq!(agree, [true; 4]);
    }

    #[test]
    fn umeyama_recovers_scale() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let a = random_set(&mut rng, 10);
        let r = random_rotation(&mut rng);
        let b: Vec<_> = a
            .iter()
            .map(|p| 2.5 * (r * p) + Vector3::new(0.1, 0.2, 0.3))
            .collect();
        let s = umeyama(&a, &b, true).unwrap();
        assert!((s.scale - 2.5).abs() < 1e-12);
        assert!(UnitQuaternion::from_rotation_matrix(&s.rotation).angle_to(&r) < 1e-12);
    }

    #[test]
    fn degenerate_input_is_an_error() {
        let p = |x: f64| Vector3::new(x, 2.0 * x, -x);
        let line = [p(0.0), p(1.0), p(2.0), p(3.0)];
        assert_eq!(kabsch(&line, &line), Err(RigidError::Degenerate));
        let same = [Vector3::new(1.0, 1.0, 1.0); 4];
        assert_eq!(kabsch(&same, &same), Err(RigidError::Degenerate));
        assert_eq!(
            kabsch(&line[..2], &line[..2]),
            Err(RigidError::TooFewPoints(2))
        );
        assert_eq!(
            kabsch(&line, &line[..3]),
            Err(RigidError::SizeMismatch(4, 3))
        );
        let mut nan = line;
        nan[1].y = f64::NAN;
        assert_eq!(kabsch(&nan, &line), Err(RigidError::NonFinite));
    }
}
