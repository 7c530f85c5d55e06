//! Every kind of configuration mistake stops a service with exit status 2 and one line on
//! stderr that names the file and the key (issue: foundation, "Done when").

mod common;

use std::process::Command;

use common::bin;
use pp_runtime::testing::TestDeployment;

/// Runs `program` on a config whose body is `body`; returns (exit code, stderr lines).
fn run_with(
    program: &str,
    args: &[&str],
    t: &TestDeployment,
    body: &str,
) -> (Option<i32>, Vec<String>, String) {
    let path = t.write_config(body);
    let path = path.display().to_string();
    let mut cmd = Command::new(bin(program));
    for a in args {
        cmd.arg(a);
    }
    let out = cmd
        .arg("--config")
        .arg(&path)
        .output()
        .expect("run service");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<String> = stderr
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(String::from)
        .collect();
    (out.status.code(), lines, path)
}

fn assert_one_line_error(code: Option<i32>, lines: &[String], path: &str, key: &str, what: &str) {
    assert_eq!(code, Some(2), "exit status; stderr: {lines:?}");
    assert_eq!(lines.len(), 1, "expected one line, got {lines:?}");
    let l = &lines[0];
    assert!(l.starts_with("error: "), "{l}");
    assert!(l.contains(path), "file not named: {l}");
    assert!(
        l.contains(&format!("key `{key}`")),
        "key {key} not named: {l}"
    );
    assert!(l.contains(what), "{what:?} not said: {l}");
}

#[test]
fn missing_file_names_the_file() {
    let missing = "/nonexistent/pointpolicy.toml";
    let out = Command::new(bin("pp-camera"))
        .args(["--config", missing])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.is_empty()).collect();
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].contains(missing) && lines[0].contains("cannot read"),
        "{}",
        lines[0]
    );
}

#[test]
fn unknown_key_is_named() {
    let t = TestDeployment::new("cfgunknown");
    let (code, lines, path) = run_with("pp-camera", &[], &t, "[camera]\nfsp = 30.0\n");
    assert_one_line_error(code, &lines, &path, "camera.fsp", "unknown field");
}

#[test]
fn wrong_type_is_named() {
    let t = TestDeployment::new("cfgtype");
    let (code, lines, path) = run_with(
        "pp-watchdog",
        &[],
        &t,
        "[watchdog]\nstop_after_misses = \"three\"\n",
    );
    assert_one_line_error(
        code,
        &lines,
        &path,
        "watchdog.stop_after_misses",
        "invalid type",
    );
}

#[test]
fn value_out_of_range_is_named() {
    let t = TestDeployment::new("cfgrange");
    let (code, lines, path) = run_with(
        "pp-franka-bridge",
        &[],
        &t,
        "[franka-bridge]\nstate_rate_hz = 20.0\n",
    );
    assert_one_line_error(
        code,
        &lines,
        &path,
        "franka-bridge.state_rate_hz",
        "expected a value in 100..=1000, found 20",
    );
}

#[test]
fn a_watchdog_that_does_not_watch_the_bridge_is_refused() {
    // Leaving the bridge out of the list silently turned off Stop on a bridge fault.
    let t = TestDeployment::new("cfgnobridge");
    let (code, lines, path) = run_with(
        "pp-watchdog",
        &[],
        &t,
        "[watchdog]\nservices = [\"camera\", \"tracker\", \"policy\", \"controller\"]\n",
    );
    assert_one_line_error(
        code,
        &lines,
        &path,
        "watchdog.services",
        "expected the list to include \"franka-bridge\"",
    );
}

#[test]
fn real_time_priorities_above_the_units_limit_are_refused() {
    // The units allow LimitRTPRIO=90: a priority above it passed validation and then failed
    // (or, for the bridge's loop, franka-rs' default of 99 did) under systemd.
    let t = TestDeployment::new("cfgprio");
    let (code, lines, path) = run_with(
        "pp-tracker",
        &[],
        &t,
        "[tracker.realtime]\nfifo_priority = 95\n",
    );
    assert_one_line_error(
        code,
        &lines,
        &path,
        "tracker.realtime.fifo_priority",
        "expected a value in 1..=90, found 95",
    );
    let (code, lines, path) = run_with(
        "pp-franka-bridge",
        &[],
        &t,
        "[franka-bridge]\nbackend = \"fci\"\n[franka-bridge.fci]\nhost = \"127.0.0.1\"\nloop_priority = 99\n",
    );
    assert_one_line_error(
        code,
        &lines,
        &path,
        "franka-bridge.fci.loop_priority",
        "expected a value in 1..=90, found 99",
    );
}

#[test]
fn the_launcher_reports_its_own_section_the_same_way() {
    let t = TestDeployment::new("cfglaunch");
    let (code, lines, path) = run_with(
        "pointpolicy",
        &["run"],
        &t,
        "[launcher]\nrestart = \"sometimes\"\n",
    );
    assert_one_line_error(code, &lines, &path, "launcher.restart", "unknown variant");
}

#[test]
fn unknown_section_and_bad_deployment_name_are_named() {
    let t = TestDeployment::new("cfgsection");
    let (code, lines, path) = run_with("pp-tracker", &[], &t, "[trackr]\nobject_points = 0\n");
    assert_one_line_error(code, &lines, &path, "trackr", "unknown section");
    let path = t.dir.join("bad-name.toml");
    std::fs::write(&path, "[deployment]\nname = \"Robot A\"\n").unwrap();
    let out = Command::new(bin("pp-policy"))
        .arg("--config")
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr.contains("key `deployment.name`"), "{stderr}");
}

#[test]
fn a_replay_without_its_recording_or_of_a_file_that_is_not_one_is_named() {
    let t = TestDeployment::new("cfgreplay");
    let (code, lines, path) = run_with("pp-camera", &[], &t, "[camera]\nbackend = \"mcap\"\n");
    assert_one_line_error(code, &lines, &path, "camera.mcap", "[camera.mcap]");

    let not_mcap = t.dir.join("notes.mcap");
    std::fs::write(&not_mcap, "not a recording\n").unwrap();
    let body = format!(
        "[camera]\nbackend = \"mcap\"\n[camera.mcap]\npath = {:?}\n",
        not_mcap.display().to_string()
    );
    let (code, lines, path) = run_with("pp-camera", &[], &t, &body);
    assert_one_line_error(code, &lines, &path, "camera.mcap.path", "not an MCAP file");
    assert!(lines[0].contains("notes.mcap"), "{}", lines[0]);
}

#[test]
fn drawn_instances_without_their_seed_are_named() {
    let t = TestDeployment::new("cfgdrawn");
    let (code, lines, path) = run_with(
        "pp-sim",
        &[],
        &t,
        "[sim]\ntask = \"close_drawer\"\ninstance = \"drawn\"\n",
    );
    assert_one_line_error(code, &lines, &path, "sim.instance_seed", "needs the seed");
    let (code, lines, path) = run_with(
        "pp-sim",
        &[],
        &t,
        "[sim]\ntask = \"close_drawer\"\ninstance = \"novel\"\ninstance_seed = 5\n",
    );
    assert_one_line_error(code, &lines, &path, "sim.instance_seed", "drawn");
}
