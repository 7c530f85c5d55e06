//! The learned policy's cycle allocates nothing once started (DESIGN 4): a counting global
//! allocator watches `act` on a model trained here, history full and ensembler wrapped.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use pp_policy::act_on;
use shared_types::{ActionFrame, KeypointFrame, TrackingStatus};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Counting on the measuring thread only (ONNX Runtime's own threads are not the cycle's).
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

#[test]
fn a_cycle_of_the_onnx_policy_allocates_nothing() {
    let model = common::tiny_model("datasets/close_drawer.npz");
    let mut policy = common::load(&model);
    let fx = common::fixture(&model);
    let n = fx["frames_objects"].shape[1];
    let frames = fx["frames_robot"].shape[0];
    // SAFETY: KeypointFrame and ActionFrame are plain data: all zeros is a valid value.
    let mut obs: KeypointFrame = unsafe { std::mem::zeroed() };
    let mut action: ActionFrame = unsafe { std::mem::zeroed() };
    obs.object_count = n as u32;
    obs.tracking = TrackingStatus::Ok as u32;
    let mut worst = 0;
    for cycle in 0..40 {
        let k = cycle % frames;
        for p in 0..9 {
            for a in 0..3 {
                obs.robot_points_m[p][a] = fx["frames_robot"].data[(k * 9 + p) * 3 + a];
            }
        }
        for p in 0..n {
            for a in 0..3 {
                obs.object_points_m[p][a] = fx["frames_objects"].data[(k * n + p) * 3 + a];
            }
        }
        obs.cycle_id = cycle as u64 + 1;
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        COUNTING.with(|c| c.set(true));
        let result = act_on(&mut policy, &obs, &mut action);
        COUNTING.with(|c| c.set(false));
        let made = ALLOCATIONS.load(Ordering::SeqCst) - before;
        assert_eq!(result, Ok(()), "cycle {cycle}");
        // The first cycles warm ONNX Runtime's and the ensembler's paths.
        if cycle >= 2 {
            worst = worst.max(made);
        }
    }
    assert_eq!(worst, 0, "allocations in a cycle");
}
