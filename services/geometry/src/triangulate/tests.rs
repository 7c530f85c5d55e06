use super::*;
use nalgebra::Isometry3;
use opencv::core::{Mat, MatTraitConst, Point2d, TermCriteria, Vector};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// A camera at `eye` looking at `target`, with a plausible RealSense-like K.
fn camera_at(
    rng: &mut impl Rng,
    eye: Vector3<f64>,
    target: Vector3<f64>,
    dist: [f64; 5],
) -> Camera {
    let up = Vector3::new(
        rng.random_range(-0.2..0.2),
        rng.random_range(-0.2..0.2),
        1.0,
    )
    .normalize();
    let k = Matrix3::new(
        rng.random_range(550.0..700.0),
        0.0,
        rng.random_range(300.0..340.0),
        0.0,
        rng.random_range(550.0..700.0),
        rng.random_range(220.0..260.0),
        0.0,
        0.0,
        1.0,
    );
    Camera::looking_at("cam", [640, 480], k, dist, eye, target, up)
}

fn stereo(rng: &mut impl Rng, dist: [f64; 5]) -> (Camera, Camera) {
    let target = Vector3::new(0.5, 0.0, 0.1);
    let a = Vector3::new(
        rng.random_range(0.9..1.3),
        rng.random_range(0.3..0.7),
        rng.random_range(0.4..0.8),
    );
    let b = Vector3::new(
        rng.random_range(0.9..1.3),
        rng.random_range(-0.7..-0.3),
        rng.random_range(0.4..0.8),
    );
    (
        camera_at(rng, a, target, dist),
        camera_at(rng, b, target, dist),
    )
}

fn random_point(rng: &mut impl Rng) -> Vector3<f64> {
    Vector3::new(
        rng.random_range(0.3..0.7),
        rng.random_range(-0.2..0.2),
        rng.random_range(0.0..0.3),
    )
}

fn mat34(p: &nalgebra::Matrix3x4<f64>) -> Mat {
    let rows: Vec<[f64; 4]> = (0..3)
        .map(|i| [p[(i, 0)], p[(i, 1)], p[(i, 2)], p[(i, 3)]])
        .collect();
    Mat::from_slice_2d(&rows).unwrap()
}

#[test]
fn agrees_with_opencv_triangulate_points_on_noise_free_views() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for _ in 0..200 {
        let (c1, c2) = stereo(&mut rng, [0.0; 5]);
        let x = random_point(&mut rng);
        let (p1, p2) = (c1.project(&x).unwrap(), c2.project(&x).unwrap());
        let ours = triangulate(&[&c1, &c2], &[p1, p2], &TriangulationSettings::default()).unwrap();

        let v1: Vector<Point2d> = Vector::from_iter([Point2d::new(p1.x, p1.y)]);
        let v2: Vector<Point2d> = Vector::from_iter([Point2d::new(p2.x, p2.y)]);
        let mut h = Mat::default();
        opencv::calib3d::triangulate_points(
            &mat34(&c1.projection_matrix()),
            &mat34(&c2.projection_matrix()),
            &v1,
            &v2,
            &mut h,
        )
        .unwrap();
        let w = *h.at_2d::<f64>(3, 0).unwrap();
        let cv = Vector3::new(
            *h.at_2d::<f64>(0, 0).unwrap() / w,
            *h.at_2d::<f64>(1, 0).unwrap() / w,
            *h.at_2d::<f64>(2, 0).unwrap() / w,
        );
        let rel = (ours.point - cv).norm() / cv.norm();
        assert!(
            rel < 1e-6,
            "ours {:?} opencv {cv:?} rel {rel:e}",
            ours.point
        );
        assert!((ours.point - x).norm() < 1e-9);
        assert!(ours.max_reprojection_px() < 1e-6);
    }
}

#[test]
fn undistortion_agrees_with_opencv_undistort_points() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for _ in 0..100 {
        let dist = [
            rng.random_range(-0.2..0.2),
            rng.random_range(-0.1..0.1),
            rng.random_range(-0.002..0.002),
            rng.random_range(-0.002..0.002),
            rng.random_range(-0.02..0.02),
        ];
        let (c, _) = stereo(&mut rng, dist);
        let px = Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0));
        let ours = c.undistort(&px);
        let ours_px = c.k * Vector3::new(ours.x, ours.y, 1.0);

        let k: Vec<[f64; 3]> = (0..3)
            .map(|i| [c.k[(i, 0)], c.k[(i, 1)], c.k[(i, 2)]])
            .collect();
        let k = Mat::from_slice_2d(&k).unwrap();
        let d = Mat::from_slice(&dist).unwrap().try_clone().unwrap();
        let src: Vector<Point2d> = Vector::from_iter([Point2d::new(px.x, px.y)]);
        let mut dst: Vector<Point2d> = Vector::new();
        // COUNT | EPS, iterated to convergence (OpenCV's default stops after 5 iterations).
        let criteria = TermCriteria::new(3, 200, 1e-14).unwrap();
        opencv::calib3d::undistort_points_iter(
            &src,
            &mut dst,
            &k,
            &d,
            &Mat::default(),
            &k,
            criteria,
        )
        .unwrap();
        let cv = dst.get(0).unwrap();
        let diff = ((ours_px.x - cv.x).powi(2) + (ours_px.y - cv.y).powi(2)).sqrt();
        assert!(
            diff < 1e-6,
            "pixel {px:?}: ours {ours_px:?} opencv {cv:?} ({diff:e} px)"
        );
    }
}

#[test]
fn refinement_beats_dlt_with_one_pixel_noise() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    let noise = Normal::new(0.0, 1.0).unwrap();
    let mut better = 0;
    for _ in 0..1000 {
        let (c1, c2) = stereo(&mut rng, [-0.05, 0.02, 0.0, 0.0, 0.0]);
        let x = random_point(&mut rng);
        let mut px = [c1.project(&x).unwrap(), c2.project(&x).unwrap()];
        for p in px.iter_mut() {
            p.x += noise.sample(&mut rng);
            p.y += noise.sample(&mut rng);
        }
        let cams = [&c1, &c2];
        let dlt = triangulate_dlt(&cams, &px).unwrap();
        let refined = triangulate(&cams, &px, &TriangulationSettings::default()).unwrap();
        let sq = |e: [f64; MAX_VIEWS]| e[0] * e[0] + e[1] * e[1];
        if sq(refined.reprojection_px) < sq(reprojection_errors(&cams, &px, &dlt)) {
            better += 1;
        }
    }
    assert!(better >= 950, "refined better in only {better} of 1000");
}

#[test]
fn behind_camera_and_parallel_rays_are_refused() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let (c1, c2) = stereo(&mut rng, [0.0; 5]);
    // A point behind camera 1 (beyond it, away from the scene) that camera 2 sees in front:
    // the two rays meet there, and the DLT finds it.
    let x = random_point(&mut rng);
    let behind = c1.centre() + 0.3 * (c1.centre() - Vector3::new(0.5, 0.0, 0.1));
    assert!(c1.to_camera(&behind).z < 0.0 && c2.to_camera(&behind).z > 0.0);
    let pc = c1.to_camera(&behind);
    let p1 = c1.pixel_of_normalised(pc.x / pc.z, pc.y / pc.z);
    let p2 = c2.project(&behind).unwrap();
    let r = triangulate(&[&c1, &c2], &[p1, p2], &TriangulationSettings::default());
    assert_eq!(r, Err(TriangulationError::BehindCamera { view: 0 }));

    // Two cameras 1 mm apart: rays almost parallel.
    let mut c3 = c1.clone();
    let shift = Isometry3::translation(0.001, 0.0, 0.0);
    c3.base_to_camera = shift * c1.base_to_camera;
    let r = triangulate(
        &[&c1, &c3],
        &[c1.project(&x).unwrap(), c3.project(&x).unwrap()],
        &TriangulationSettings::default(),
    );
    assert!(
        matches!(r, Err(TriangulationError::NearParallelRays { .. })),
        "{r:?}"
    );
    assert!(matches!(
        triangulate(&[&c1], &[p1], &TriangulationSettings::default()),
        Err(TriangulationError::TooFewViews(1))
    ));
    let nan = Vector2::new(f64::NAN, 1.0);
    assert!(matches!(
        triangulate(&[&c1, &c2], &[nan, p2], &TriangulationSettings::default()),
        Err(TriangulationError::NonFinite)
    ));
}
