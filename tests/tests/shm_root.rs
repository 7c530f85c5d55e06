//! A deployment with a shared-memory folder of its own (`[deployment] shm_dir`): the
//! skeleton deployment runs end to end with every segment in that folder and none in the
//! host's `/dev/shm`, where another user could have created its names first; a service
//! started outside the folder's binding refuses to start and names the key.
//!
//! The launcher binds the folder as root (the CI machine's user, as on a robot PC under sudo).

mod common;

use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{bin, skeleton_config};
use pp_runtime::ipc::iceoryx2_prefix;
use pp_runtime::testing::TestDeployment;

fn names_with_prefix(dir: &std::path::Path, prefix: &str) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

fn skeleton_with_shm_dir(t: &TestDeployment, shm: &std::path::Path) -> std::path::PathBuf {
    skeleton_config(t, &format!("shm_dir = \"{}\"\n", shm.display()))
}

#[test]
fn a_deployment_with_its_own_shm_dir_runs_without_a_name_in_the_hosts_dev_shm() {
    // SAFETY: geteuid has no preconditions.
    assert_eq!(
        unsafe { libc::geteuid() },
        0,
        "the launcher binds shm_dir as root: run the tests as root, as CI does"
    );
    let t = TestDeployment::new("shmroot");
    let shm = t.dir.join("shm");
    std::fs::create_dir(&shm).unwrap();
    std::fs::set_permissions(&shm, std::fs::Permissions::from_mode(0o700)).unwrap();
    let config = skeleton_with_shm_dir(&t, &shm);
    let prefix = iceoryx2_prefix(&t.name);
    let report = t.dir.join("report.json");
    let launcher = Command::new(bin("pointpolicy"))
        .args(["run", "--duration", "5", "--config"])
        .arg(&config)
        .arg("--report-json")
        .arg(&report)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    // While it runs: its segments in its folder, none in the host's.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut seen_in_own = Vec::new();
    while Instant::now() < deadline && seen_in_own.len() < 6 {
        seen_in_own = names_with_prefix(&shm, &prefix);
        assert_eq!(
            names_with_prefix(std::path::Path::new("/dev/shm"), &prefix),
            Vec::<String>::new(),
            "a segment in the host's /dev/shm"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        seen_in_own.len() >= 6,
        "the deployment's segments are not in {}: {seen_in_own:?}",
        shm.display()
    );

    let out = launcher.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let commands = r["commands"]["total"].as_u64().unwrap();
    assert!(
        commands >= 15,
        "the services did not talk: {commands} commands\n{stdout}"
    );
    assert_eq!(
        names_with_prefix(std::path::Path::new("/dev/shm"), &prefix),
        Vec::<String>::new()
    );
    assert_eq!(
        names_with_prefix(&shm, &prefix),
        Vec::<String>::new(),
        "left in its folder"
    );
    assert_eq!(t.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn a_service_outside_its_deployments_shm_dir_refuses_to_start_naming_the_key() {
    let t = TestDeployment::new("shmout");
    let shm = t.dir.join("shm");
    std::fs::create_dir(&shm).unwrap();
    std::fs::set_permissions(&shm, std::fs::Permissions::from_mode(0o700)).unwrap();
    let config = skeleton_with_shm_dir(&t, &shm);
    let out = Command::new(bin("pp-watchdog"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("deployment.shm_dir") && stderr.contains("/dev/shm is not"),
        "{stderr}"
    );
    assert_eq!(
        names_with_prefix(&shm, &iceoryx2_prefix(&t.name)),
        Vec::<String>::new()
    );
}
