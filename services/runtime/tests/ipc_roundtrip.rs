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

/// The service files of `t`'s deployment (iceoryx2's static configurations).
fn service_files(t: &TestDeployment) -> Vec<std::path::PathBuf> {
    let dir = t.iceoryx2_root().join("services");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn a_service_whose_creator_died_while_creating_it_does_not_block_the_deployment() {
    use std::os::unix::fs::PermissionsExt;
    let t = TestDeployment::new("abandoned");
    // A real service file, kept aside once complete, then put back as iceoryx2 leaves it when
    // its creator is killed before finishing: still writable (0600), and from long ago.
    let (path, bytes) = {
        let a = Ipc::open(&t.deployment(), "creator").unwrap();
        let _out = a.publisher::<KeypointFrame>().unwrap();
        let files = service_files(&t);
        let path = files
            .iter()
            .find(|p| p.extension().is_some_and(|e| e == "service"))
            .cloned()
            .unwrap_or_else(|| panic!("a service file: {files:?}"));
        let bytes = std::fs::read(&path).unwrap();
        (path, bytes)
    };
    assert!(!path.exists(), "the service is gone with its last port");
    std::fs::write(&path, &bytes).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    let long_ago = libc::timespec {
        tv_sec: 1_000_000_000,
        tv_nsec: 0,
    };
    let c_path = std::ffi::CString::new(path.to_string_lossy().as_bytes()).unwrap();
    // SAFETY: utimensat(2) on a path this test wrote, with two valid timespecs.
    assert_eq!(
        unsafe {
            libc::utimensat(
                libc::AT_FDCWD,
                c_path.as_ptr(),
                [long_ago, long_ago].as_ptr(),
                0,
            )
        },
        0
    );

    // Before: every service opening the topic failed with HangsInCreation, for good.
    let b = Ipc::open(&t.deployment(), "restarted").unwrap();
    let out = b.publisher::<KeypointFrame>();
    assert!(out.is_ok(), "{:?}", out.err());
    let sub = b.subscriber::<KeypointFrame>().unwrap();
    out.unwrap()
        .publish_in_place(|f| {
            f.cycle_id = 7;
            true
        })
        .unwrap();
    assert_eq!(sub.latest().unwrap().map(|f| f.cycle_id), Some(7));
}
