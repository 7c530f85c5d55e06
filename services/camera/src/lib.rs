//! The camera service: captures two views, pairs them into one [`StereoFrame`] written straight
//! into shared memory, and marks every k-th frame as the start of a control cycle (DESIGN 4).
//!
//! Device backends sit behind [`CameraBackend`]; today the `pattern` backend (a synthetic test
//! pattern, like V4L2's vivid driver), `v4l2` and `file`. The `sim` backend is event-driven
//! instead: each frame the simulator publishes becomes one StereoFrame ([`copy_sim_frame`]);
//! `mcap` plays a recording of `pp-recorder` back ([`replay`]). Whichever fills a frame, one
//! [`FrameHealth`] judges it for the heartbeat (flawed frames Degraded, a failed capture Faulted).

#![forbid(unsafe_code)]

pub mod backend;
pub mod config;
pub mod cycle;
pub mod file;
pub mod health;
pub mod pattern;
pub mod replay;
pub mod v4l2;

pub use backend::CameraBackend;
pub use config::CameraConfig;
pub use cycle::CycleMarker;
pub use health::FrameHealth;

use shared_types::StereoFrame;

/// Flags LATE the view captured more than `tolerance_ns` after the other: the pair does not show
/// one instant. Returns whether any view of the frame carries a flag (dropped, frozen, late).
pub fn flag_pairing(frame: &mut StereoFrame, tolerance_ns: u64) -> bool {
    let [a, b] = frame.header.stamps.t_capture_ns;
    if a.abs_diff(b) > tolerance_ns {
        let later = usize::from(b > a);
        frame.header.view_flags[later] |= shared_types::view_flags::LATE;
    }
    frame.header.view_flags.iter().any(|f| *f != 0)
}

/// Fills `frame` from a simulator frame `src`: both views (one copy each, from one shared-memory
/// sample into another), their capture stamps and flags, the cycle mark. Allocation-free.
pub fn copy_sim_frame(
    src: &StereoFrame,
    marker: &mut CycleMarker,
    frame_seq: u64,
    frame: &mut StereoFrame,
) {
    frame.images.copy_from_slice(&src.images);
    frame.header.stamps = shared_types::CycleStamps {
        t_capture_ns: src.header.stamps.t_capture_ns,
        t_camera_publish_ns: pp_runtime::monotonic_ns(),
        episode: src.header.stamps.episode,
        cycle_epoch: pp_runtime::process_epoch(),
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
    s.cycle_epoch = pp_runtime::process_epoch();
    s.t_camera_publish_ns = pp_runtime::monotonic_ns();
    Ok(())
}

#[cfg(test)]
mod pairing_tests {
    use super::*;
    use shared_types::view_flags;

    #[test]
    fn the_later_view_of_a_split_pair_is_late() {
        let mut frame: Box<StereoFrame> = shared_types::zeroed_box();
        frame.header.stamps.t_capture_ns = [1_000_000, 1_000_000 + 10_000_000];
        assert!(
            !flag_pairing(&mut frame, 16_000_000),
            "10 ms apart at 30 fps is one instant"
        );
        frame.header.stamps.t_capture_ns = [40_000_000, 1_000_000];
        assert!(flag_pairing(&mut frame, 16_000_000));
        assert_eq!(frame.header.view_flags, [view_flags::LATE, 0]);
    }
}
