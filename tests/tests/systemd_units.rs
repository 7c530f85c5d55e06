//! The systemd units of deploy/systemd pass `systemd-analyze verify` and, per service (the
//! template with its drop-ins), `systemd-analyze security --offline` at an exposure of at most
//! 4.0 (issue: safety that survives faults, "Hardening"). Before, every unit rated 7.6
//! (EXPOSED). `systemd-analyze` comes from Debian's `systemd` package (scripts/setup.sh).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::bin;

/// The services systemd runs: all but the simulator (the launcher's, for development).
fn services() -> impl Iterator<Item = &'static str> {
    shared_types::ServiceId::ALL
        .into_iter()
        .filter(|s| *s != shared_types::ServiceId::Sim)
        .map(|s| s.as_str())
}

/// `pointpolicy@<service>.service` as systemd assembles it: the template with `%i` filled and
/// the service's drop-ins after it (later assignments override, empty ones reset); ExecStart
/// is this build's binary, which `verify` requires to exist.
fn instance(dir: &Path, service: &str) -> PathBuf {
    let units = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd");
    let mut text = std::fs::read_to_string(units.join("pointpolicy@.service"))
        .expect("the template unit")
        .replace("%i", service)
        .replace(
            &format!("/usr/local/bin/pp-{service}"),
            &bin(&format!("pp-{service}")).display().to_string(),
        );
    let dropins = units.join(format!("pointpolicy@{service}.service.d"));
    if let Ok(entries) = std::fs::read_dir(&dropins) {
        let mut files: Vec<PathBuf> = entries.map(|e| e.unwrap().path()).collect();
        files.sort();
        for f in files {
            text.push('\n');
            text.push_str(&std::fs::read_to_string(f).unwrap());
        }
    }
    let path = dir.join(format!("pointpolicy@{service}.service"));
    std::fs::write(&path, text).unwrap();
    path
}

fn units_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pp-units-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn every_unit_verifies_without_a_warning() {
    let dir = units_dir("verify");
    let units = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd");
    std::fs::copy(
        units.join("pointpolicy.target"),
        dir.join("pointpolicy.target"),
    )
    .unwrap();
    let mut cmd = Command::new("systemd-analyze");
    cmd.arg("verify").arg(dir.join("pointpolicy.target"));
    for s in services() {
        cmd.arg(instance(&dir, s));
    }
    let out = cmd
        .output()
        .expect("systemd-analyze (scripts/setup.sh installs systemd)");
    let said =
        String::from_utf8_lossy(&out.stderr).to_string() + &String::from_utf8_lossy(&out.stdout);
    // Lines about the host (its own units, a missing user) are not the units' own.
    let ours: Vec<&str> = said.lines().filter(|l| l.contains("pointpolicy")).collect();
    assert!(
        out.status.success() && ours.is_empty(),
        "systemd-analyze verify:\n{said}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_service_unit_is_exposed_at_most_4_0() {
    let dir = units_dir("security");
    let mut levels = Vec::new();
    for s in services() {
        let unit = instance(&dir, s);
        let out = Command::new("systemd-analyze")
            .args(["security", "--offline=true", "--no-pager"])
            .arg(&unit)
            .output()
            .expect("systemd-analyze (scripts/setup.sh installs systemd)");
        let text = String::from_utf8_lossy(&out.stdout);
        let level: f64 = text
            .lines()
            .find_map(|l| l.split("Overall exposure level for ").nth(1))
            .and_then(|rest| rest.split(": ").nth(1))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{s}: no exposure level in\n{text}"));
        levels.push((s, level));
    }
    let _ = std::fs::remove_dir_all(&dir);
    // Camera, tracker, policy, controller, bridge, watchdog, recorder, gateway (the simulator
    // has none).
    assert_eq!(levels.len(), 8, "one unit per service: {levels:?}");
    assert!(
        levels.iter().all(|(_, l)| *l <= 4.0),
        "exposure above 4.0: {levels:?}"
    );
}

/// The last value of `key` in an assembled unit (an empty assignment resets a list).
fn directive(unit: &str, key: &str) -> Vec<String> {
    let mut values = Vec::new();
    for line in unit.lines() {
        if let Some(v) = line.strip_prefix(&format!("{key}=")) {
            if v.is_empty() {
                values.clear();
            } else {
                values.extend(v.split_whitespace().map(str::to_owned));
            }
        }
    }
    values
}

#[test]
fn only_the_bridge_and_the_gateway_reach_the_network_and_every_unit_has_its_own_shm() {
    let dir = units_dir("network");
    for s in services() {
        let unit = std::fs::read_to_string(instance(&dir, s)).unwrap();
        assert_eq!(directive(&unit, "IPAddressDeny"), ["any"], "{s}");
        let allowed = directive(&unit, "IPAddressAllow");
        let private = directive(&unit, "PrivateNetwork");
        match s {
            "franka-bridge" => assert_eq!(allowed, ["172.16.0.2"], "{s}"),
            "recorder" => assert_eq!(allowed, ["localhost"], "{s}"),
            // Its peers' addresses come from the configuration at installation; none before.
            "gateway" => assert_eq!(
                (allowed.len(), private.last().map(String::as_str)),
                (0, Some("no")),
                "{s}"
            ),
            _ => assert_eq!(
                (allowed.len(), private.as_slice()),
                (0, &["yes".to_owned()][..]),
                "{s}"
            ),
        }
        assert!(
            directive(&unit, "BindPaths").contains(&"/run/pointpolicy/shm:/dev/shm".to_owned()),
            "{s}: the host's /dev/shm"
        );
    }
    // The deployment's file names the same folder, which every service checks.
    let config = include_str!("../../deploy/config/pointpolicy.toml");
    assert!(config.contains("shm_dir = \"/run/pointpolicy/shm\""));
    let _ = std::fs::remove_dir_all(&dir);
}
