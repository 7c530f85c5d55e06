//! Frames published through the runtime's ports arrive intact, and an isolated deployment
//! leaves nothing behind.

use iceoryx2::prelude::*;
use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use shared_types::{KeypointFrame, NO_CYCLE, StereoFrame};

#[test]
fn keypoint_and_stereo_frames_round_trip_and_leave_nothing_behind() {
    let t = TestDeployment::new("roundtrip");
    {
        let a = Ipc::open(&t.deployment(), "writer").unwrap();
        let b = Ipc::open(&t.deployment(), "reader").unwrap();
        let sub = b.subscriber::<KeypointFrame>().unwrap();
        let stereo_sub = b.subscriber::<StereoFrame>().unwrap();
        let out = a.publisher::<KeypointFrame>().unwrap();
        let stereo_out = a.publisher::<StereoFrame>().unwrap();

        out.publish_in_place(|f| {
            f.cycle_id = 41;
            f.object_count = 3;
            f.object_points_m[2] = [0.1, 0.2, 0.3];
            true
        })
        .unwrap();
        stereo_out
            .publish_in_place(|f| {
                f.header.frame_seq = 9;
                f.header.cycle_id = NO_CYCLE;
                f.images[1].fill(7);
                true
            })
            .unwrap();

        // The subscriber's listener is woken: a WaitSet attached to it returns at once.
        let ws = b.waitset().unwrap();
        let guard = ws.attach_notification(sub.listener()).unwrap();
        let mut woke = false;
        ws.wait_and_process_once_with_timeout(
            |id| {
                woke |= id.has_event_from(&guard);
                CallbackProgression::Continue
            },
            core::time::Duration::from_secs(2),
        )
        .unwrap();
        assert!(woke, "the listener was not woken by the publisher");

        let got = sub.latest().unwrap().expect("a keypoint frame");
        assert_eq!(
            (got.cycle_id, got.object_count, got.object_points_m[2]),
            (41, 3, [0.1, 0.2, 0.3])
        );
        let mut seen = 0;
        stereo_sub
            .drain(|f| {
                assert_eq!(f.header.frame_seq, 9);
                assert!(f.images[1].iter().all(|p| *p == 7));
                seen += 1;
            })
            .unwrap();
        assert_eq!(seen, 1);
        assert!(!t.leftovers().is_empty(), "live ports should own files");
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}
