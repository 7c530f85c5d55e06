//! The camera service: captures two views, pairs them into one [`StereoFrame`] written straight
//! into shared memory, and marks every k-th frame as the start of a control cycle (DESIGN 4).
//!
//! Device backends sit behind [`CameraBackend`]; today the `pattern` backend (a synthetic test
//! pattern, like V4L2's vivid driver); `v4l2` and `file` come with the perception issue. The
//! `sim` backend is event-driven instead: each frame the simulator publishes becomes one
//! StereoFrame ([`copy_sim_frame`]).

pub mod backend;
pub mod config;
pub mod cycle;
pub mod pattern;

pub use backend::CameraBackend;
pub use config::CameraConfig;
pub use cycle::CycleMarker;

use shared_types::StereoFrame;

/// Fills `frame` from a simulator frame `src`: both views (one copy each, from one shared-memory
/// sample into another), their capture stamps and flags, the cycle mark. Allocation-free.
pub fn copy_sim_frame(src: &StereoFrame, marker: &mut CycleMarker, frame_seq: u64, frame: &mut StereoFrame) {
    frame.images.copy_from_slice(&src.images);
    frame.header.stamps = shared_types::CycleStamps {
        t_capture_ns: src.header.stamps.t_capture_ns,
        t_camera_publish_ns: pp_runtime::monotonic_ns(),
        ..shared_types::CycleStamps::default()
    };
    frame.header.frame_seq = frame_seq;
    frame.header.cycle_id = marker.mark(frame_seq);
    frame.header.view_flags = src.header.view_flags;
    frame.header.width = src.header.width;
    frame.header.height = src.header.height;
}

/// Fills `frame` from `backend`: both views and the header. Allocation-free.
pub fn capture_into(
    backend: &mut dyn CameraBackend,
    marker: &mut CycleMarker,
    frame_seq: u64,
    frame: &mut StereoFrame,
) -> Result<(), backend::CaptureError> {
    let mut flags = [0u32; 2];
    for view in 0..2 {
        let shot = backend.capture(view, &mut frame.images[view])?;
        frame.header.stamps.t_capture_ns[view] = shot.t_capture_ns;
        flags[view] = shot.flags;
    }
    frame.header.frame_seq = frame_seq;
    frame.header.cycle_id = marker.mark(frame_seq);
    frame.header.view_flags = flags;
    frame.header.width = shared_types::method::IMAGE_WIDTH as u32;
    frame.header.height = shared_types::method::IMAGE_HEIGHT as u32;
    let s = &mut frame.header.stamps;
    (s.t_tracked_ns, s.t_action_ns, s.t_command_ns, s.t_bridge_ns) = (0, 0, 0, 0);
    s.t_camera_publish_ns = pp_runtime::monotonic_ns();
    Ok(())
}
