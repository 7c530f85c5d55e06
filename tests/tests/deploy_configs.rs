//! The configuration files shipped in deploy/ are valid for every service that reads them, so a
//! fresh install starts and a renamed key is caught here rather than on the robot.

use std::path::Path;

use pp_runtime::config::ConfigFile;

fn ok<T>(r: Result<T, pp_runtime::config::ConfigError>) -> T {
    r.unwrap_or_else(|e| panic!("{e}"))
}

fn check(file: &str) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/config")
        .join(file);
    let f = ConfigFile::read(&path).unwrap_or_else(|e| panic!("{e}"));
    f.deployment().unwrap_or_else(|e| panic!("{e}"));
    ok(f.section::<pp_camera::CameraConfig>("camera"));
    ok(f.section::<pp_tracker::TrackerConfig>("tracker"));
    ok(f.section::<pp_policy::PolicyConfig>("policy"));
    ok(f.section::<pp_safety::EnvelopeConfig>("envelope"));
    ok(f.section::<pp_controller::ControllerConfig>("controller"));
    ok(f.section::<pp_franka_bridge::BridgeConfig>("franka-bridge"));
    ok(f.section::<pp_watchdog::WatchdogConfig>("watchdog"));
    ok(f.section::<pp_launcher::config::LauncherConfig>("launcher"));
    ok(f.section::<pp_recorder::RecorderConfig>("recorder"));
}

#[test]
fn simulator_deployment_is_valid_for_every_service() {
    check("sim.toml");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/config/sim.toml");
    let f = ConfigFile::read(&path).unwrap_or_else(|e| panic!("{e}"));
    ok(f.section::<pp_sim::config::SimConfig>("sim"));
}

#[test]
fn skeleton_deployment_is_valid_for_every_service() {
    check("skeleton.toml");
}

#[test]
fn installed_configuration_template_is_valid_for_every_service() {
    check("pointpolicy.toml");
}

#[test]
fn replay_deployment_is_valid_for_every_service() {
    check("replay.toml");
}
