//! A publisher process killed with SIGKILL is replaced by a new one, the subscriber receives
//! again, and the dead process's iceoryx2 resources are gone at the end (issue: foundation).

mod common;

use std::time::Duration;

use common::{receive_stereo, signal, start_quiet, wait_with_deadline};
use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use shared_types::StereoFrame;

#[test]
fn subscriber_receives_again_from_a_new_publisher_after_sigkill() {
    let t = TestDeployment::new("sigkill");
    let config = t.write_config("[camera]\nfps = 30.0\n");
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let sub = ipc.subscriber::<StereoFrame>().unwrap();

        let mut first = start_quiet("camera", &config);
        let before = receive_stereo(&sub, 10, Duration::from_secs(10));
        assert!(
            before.len() >= 10,
            "first publisher: only {} frames",
            before.len()
        );
        assert!(
            before.windows(2).all(|w| w[1] > w[0]),
            "frames out of order: {before:?}"
        );

        signal(&first, libc::SIGKILL);
        let status = wait_with_deadline(&mut first, Duration::from_secs(5));
        assert_eq!(
            std::os::unix::process::ExitStatusExt::signal(&status),
            Some(libc::SIGKILL)
        );
        std::thread::sleep(Duration::from_millis(200));
        let _ = receive_stereo(&sub, usize::MAX, Duration::from_millis(100)); // whatever was in flight
        assert!(
            receive_stereo(&sub, 1, Duration::from_millis(300)).is_empty(),
            "frames from a dead publisher"
        );

        let mut second = start_quiet("camera", &config);
        let after = receive_stereo(&sub, 10, Duration::from_secs(10));
        assert!(
            after.len() >= 10,
            "second publisher: only {} frames",
            after.len()
        );
        assert!(
            after[0] < *before.last().unwrap(),
            "the new publisher starts its own sequence: {after:?}"
        );

        signal(&second, libc::SIGTERM);
        let status = wait_with_deadline(&mut second, Duration::from_secs(5));
        assert_eq!(
            status.code(),
            Some(0),
            "SIGTERM must end the service cleanly"
        );
    }
    assert_eq!(
        t.leftovers(),
        Vec::<std::path::PathBuf>::new(),
        "stale iceoryx2 resources left"
    );
}
