//! The per-cycle geometry allocates nothing once built: a counting global allocator watches a
//! step of each hot function (DESIGN 4: no allocation on a hot path after start-up).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::{Isometry3, Matrix3, Translation3, Vector2, Vector3};
use pp_geometry::backtrack::BackTracker;
use pp_geometry::camera::Camera;
use pp_geometry::ensemble::{Chunk, TemporalEnsembler};
use pp_geometry::normalize::NormStats;
use pp_geometry::observation::ObservationBuilder;
use pp_geometry::triangulate::{TriangulationSettings, triangulate};
use pp_geometry::{GripperState, robot_points};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Counting is on for the measuring thread only: a library linked into the test binary may
    /// allocate on threads of its own, which says nothing about the code under test.
    static COUNTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_in(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.load(Ordering::SeqCst) - before
}

fn camera(eye: Vector3<f64>) -> Camera {
    let k = Matrix3::new(615.0, 0.0, 320.0, 0.0, 615.0, 240.0, 0.0, 0.0, 1.0);
    Camera::looking_at(
        "c",
        [640, 480],
        k,
        [0.02, -0.01, 0.0, 0.0, 0.0],
        eye,
        Vector3::new(0.5, 0.0, 0.1),
        Vector3::z(),
    )
}

#[test]
fn hot_path_geometry_does_not_allocate() {
    // Built once, before the loop.
    let (c1, c2) = (
        camera(Vector3::new(1.1, 0.5, 0.6)),
        camera(Vector3::new(1.1, -0.5, 0.6)),
    );
    let cams = [&c1, &c2];
    let settings = TriangulationSettings::default();
    let x = Vector3::new(0.5, 0.05, 0.12);
    let px: [Vector2<f64>; 2] = [c1.project(&x).unwrap(), c2.project(&x).unwrap()];
    let reset = Isometry3::from_parts(
        Translation3::new(0.45, 0.0, 0.4),
        pp_geometry::backtrack::reference_reset_orientation(),
    );
    let tracker = BackTracker::from_reset_pose(&reset);
    let mut ensembler = TemporalEnsembler::new();
    let chunk: Chunk = [[[0.4, 0.0, 0.3]; 9]; 20];
    let stats = NormStats::from_points(&[[0.0, -0.5, 0.0], [1.0, 0.5, 0.8]]).unwrap();
    let mut obs = ObservationBuilder::new(stats, 16).unwrap();
    let mut input = vec![0f32; obs.input_len()];
    let objects = [[0.5, 0.1, 0.05]; 16];

    // The counter sees allocations (a test that cannot fail would prove nothing).
    assert!(allocations_in(|| drop(std::hint::black_box(vec![1u8; 16]))) > 0);

    for step in 0..30 {
        let n = allocations_in(|| {
            let t = triangulate(&cams, &px, &settings).unwrap();
            assert!((t.point - x).norm() < 1e-9);
            let pts = robot_points(&reset, GripperState::Closed);
            obs.push(&pts, &objects, 1.0).unwrap();
            obs.build(&mut input).unwrap();
            let smooth = ensembler.step(&chunk);
            let pose = tracker.pose(&pts).unwrap();
            assert!(pose.translation.vector.norm() > 0.0 && smooth[0][0] > 0.0);
        });
        assert_eq!(n, 0, "step {step} allocated {n} times");
    }
}
