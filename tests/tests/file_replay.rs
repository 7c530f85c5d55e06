//! The camera's `file` backend replays the simulator's demonstration videos: `pp-sim demos`
//! records one demo, `pp-camera` plays its two views, and the StereoFrames carry them frame by
//! frame, paired, until the recording ends (then DROPPED).

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{bin, signal, wait_with_deadline};
use pp_runtime::ipc::Ipc;
use pp_runtime::testing::TestDeployment;
use shared_types::{StereoFrame, view_flags};

#[test]
fn the_file_backend_replays_the_simulators_demo_videos() {
    let t = TestDeployment::new("replay");
    let demos = t.dir.join("demos");
    let out = Command::new(bin("pp-sim"))
        .args([
            "demos",
            "--task",
            "close-drawer",
            "--count",
            "1",
            "--seed",
            "5",
            "--out",
        ])
        .arg(&demos)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let demo = demos.join("close_drawer/demo_000");
    let lm: serde_json::Value =
        serde_json::from_slice(&std::fs::read(demo.join("landmarks.json")).unwrap()).unwrap();
    let frames = lm["frames"].as_array().unwrap().len();

    let config = t.write_config(&format!(
        "[camera]\nbackend = \"file\"\nfps = 30.0\n[camera.file]\npaths = [\"{}\", \"{}\"]\n",
        demo.join("cam_left.avi").display(),
        demo.join("cam_right.avi").display()
    ));
    {
        let ipc = Ipc::open(&t.deployment(), "probe").unwrap();
        let sub = ipc.subscriber::<StereoFrame>().unwrap();
        let mut camera = Command::new(bin("pp-camera"))
            .arg("--config")
            .arg(&config)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let (mut fresh, mut dropped, mut last_seq) = (0usize, 0usize, None);
        let mut distinct = 0usize;
        let mut previous = vec![0u8; shared_types::method::IMAGE_BYTES];
        let end = Instant::now() + Duration::from_secs(60);
        while Instant::now() < end && dropped < 5 {
            sub.drain(|f| {
                if let Some(s) = last_seq {
                    assert!(f.header.frame_seq > s, "frames in order");
                }
                last_seq = Some(f.header.frame_seq);
                if f.header.view_flags == [view_flags::DROPPED; 2] {
                    dropped += 1;
                } else if f.header.view_flags[0] & view_flags::DROPPED == 0 {
                    fresh += 1;
                    // Demo frames differ from one another as the hand moves.
                    if f.images[0][..] != previous[..] {
                        distinct += 1;
                        previous.copy_from_slice(&f.images[0]);
                    }
                }
            })
            .unwrap();
            std::thread::sleep(Duration::from_millis(3));
        }
        signal(&camera, libc::SIGTERM);
        assert_eq!(
            wait_with_deadline(&mut camera, Duration::from_secs(5)).code(),
            Some(0)
        );
        // The subscriber joins after the first frames may have gone out, and keeps the newest 2.
        assert!(
            fresh + 10 >= frames && fresh <= frames,
            "{fresh} fresh frames of a {frames}-frame recording"
        );
        assert!(
            distinct > frames / 2,
            "the replay shows the demo moving: {distinct} distinct of {fresh}"
        );
        assert!(dropped >= 5, "after the end, frames are flagged DROPPED");
    }
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}
