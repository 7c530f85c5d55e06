//! Only SIGTERM and SIGINT end a service: one paused with SIGSTOP and continued with SIGCONT
//! (a debugger, `kill -STOP`, a VM frozen for a moment) goes on where it was. Before, the
//! runtime read the interrupted wait as a termination request and exited 0, which neither the
//! launcher nor systemd's `Restart=on-failure` restarts (issue: safety that survives faults).

mod common;

use std::time::Duration;

use common::{receive_stereo, signal, start_quiet, wait_with_deadline};
use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use shared_types::StereoFrame;

#[test]
fn a_service_stopped_and_continued_goes_on_and_only_sigterm_ends_it() {
    let t = TestDeployment::new("sigstop");
    let config = t.write_config("[camera]\nfps = 30.0\n");
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let sub = ipc.subscriber::<StereoFrame>().unwrap();
        let mut camera = start_quiet("camera", &config);
        let before = receive_stereo(&sub, 10, Duration::from_secs(10));
        assert!(before.len() >= 10, "only {} frames at first", before.len());

        for round in 0..3 {
            signal(&camera, libc::SIGSTOP);
            std::thread::sleep(Duration::from_millis(300));
            let _ = receive_stereo(&sub, usize::MAX, Duration::from_millis(50));
            signal(&camera, libc::SIGCONT);
            // Signals a terminal or a parent sends in passing: not a stop either.
            signal(&camera, libc::SIGWINCH);
            signal(&camera, libc::SIGCHLD);
            std::thread::sleep(Duration::from_millis(300));
            assert!(
                camera.try_wait().expect("poll the camera").is_none(),
                "round {round}: the camera exited after SIGCONT"
            );
            let after = receive_stereo(&sub, 5, Duration::from_secs(5));
            assert!(
                after.len() >= 5,
                "round {round}: only {} frames after SIGCONT",
                after.len()
            );
            assert!(
                after[0] > *before.last().unwrap(),
                "round {round}: the camera started over ({after:?} after {before:?})"
            );
        }

        // What a running deployment keeps in /dev/shm is its own user's alone.
        assert_eq!(
            t.writable_by_others(),
            Vec::<std::path::PathBuf>::new(),
            "shared memory other users may write"
        );
        signal(&camera, libc::SIGTERM);
        let status = wait_with_deadline(&mut camera, Duration::from_secs(5));
        assert_eq!(status.code(), Some(0), "SIGTERM ends the service cleanly");
    }
    assert_eq!(
        t.leftovers(),
        Vec::<std::path::PathBuf>::new(),
        "stale iceoryx2 resources left"
    );
}
