//! Criterion benchmarks of the per-cycle geometry:
//!
//! - 16 points from 2 views, undistorted, triangulated and refined (goal: under 50 us);
//! - one observation: 9 robot points from the pose, 16 object points, the policy's tokens
//!   (goal: under 5 us);
//! - one temporal-ensembler step (goal: under 5 us).
//!
//! `cargo bench -p pp_geometry --bench geometry`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector2, Vector3};
use pp_geometry::camera::Camera;
use pp_geometry::ensemble::{Chunk, TemporalEnsembler};
use pp_geometry::normalize::NormStats;
use pp_geometry::observation::ObservationBuilder;
use pp_geometry::triangulate::{TriangulationSettings, triangulate};
use pp_geometry::{GripperState, robot_points};

fn camera(eye: Vector3<f64>) -> Camera {
    let k = Matrix3::new(615.0, 0.0, 320.0, 0.0, 615.0, 240.0, 0.0, 0.0, 1.0);
    let dist = [0.02, -0.01, 0.0005, -0.0003, 0.0];
    Camera::looking_at(
        "c",
        [640, 480],
        k,
        dist,
        eye,
        Vector3::new(0.5, 0.0, 0.1),
        Vector3::z(),
    )
}

fn benches(c: &mut Criterion) {
    let (c1, c2) = (
        camera(Vector3::new(1.1, 0.5, 0.6)),
        camera(Vector3::new(1.1, -0.5, 0.6)),
    );
    let cams = [&c1, &c2];
    let settings = TriangulationSettings::default();
    // 16 object points with half a pixel of error, as a tracker delivers them.
    let pixels: Vec<[Vector2<f64>; 2]> = (0..16)
        .map(|i| {
            let x = Vector3::new(
                0.4 + 0.01 * i as f64,
                -0.1 + 0.012 * i as f64,
                0.02 * (i % 5) as f64,
            );
            let jitter = Vector2::new(0.5 * ((i % 3) as f64 - 1.0), 0.5 * ((i % 2) as f64 - 0.5));
            [
                c1.project(&x).unwrap() + jitter,
                c2.project(&x).unwrap() - jitter,
            ]
        })
        .collect();
    c.bench_function("triangulate+refine 16 points, 2 views", |b| {
        b.iter(|| {
            for px in &pixels {
                black_box(triangulate(&cams, px, &settings).unwrap());
            }
        })
    });

    let stats = NormStats::from_points(&[[0.0, -0.5, 0.0], [1.0, 0.5, 0.8]]).unwrap();
    let mut obs = ObservationBuilder::new(stats, 16).unwrap();
    let mut input = vec![0f32; obs.input_len()];
    let objects = [[0.5, 0.1, 0.05]; 16];
    let pose = Isometry3::from_parts(
        Translation3::new(0.45, 0.0, 0.4),
        UnitQuaternion::from_euler_angles(3.1, 0.1, 0.2),
    );
    c.bench_function("observation: 9 robot + 16 object points -> tokens", |b| {
        b.iter(|| {
            let pts = robot_points(black_box(&pose), GripperState::Open);
            obs.push(&pts, black_box(&objects), -1.0).unwrap();
            obs.build(&mut input).unwrap();
            black_box(&input);
        })
    });

    let mut ensembler = TemporalEnsembler::new();
    let chunk: Chunk = std::array::from_fn(|i| [[0.4 + 0.001 * i as f64, 0.0, 0.3]; 9]);
    c.bench_function("temporal ensembler step", |b| {
        b.iter(|| black_box(ensembler.step(black_box(&chunk))))
    });
}

criterion_group!(geometry, benches);
criterion_main!(geometry);
