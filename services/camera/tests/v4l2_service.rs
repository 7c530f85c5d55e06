//! Verified here without a camera (no device, no v4l2loopback on this machine): the service
//! started on a missing device stops at once with a message that names the device.

use std::process::Command;

#[test]
fn a_missing_device_stops_the_service_naming_it() {
    let dir = std::env::temp_dir().join(format!("pp-camera-v4l2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("deploy.toml");
    std::fs::write(
        &config,
        format!(
            "[deployment]\nname = \"v4l2err{}\"\n[camera]\nbackend = \"v4l2\"\n[camera.v4l2]\ndevices = [\"/dev/video-pp-none0\", \"/dev/video-pp-none1\"]\n",
            std::process::id()
        ),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_pp-camera"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "a device may come back: exit 1, restarted with back-off"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("/dev/video-pp-none0: no such device"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
