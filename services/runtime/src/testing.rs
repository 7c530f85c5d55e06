//! Isolated deployments for tests: a unique deployment name (hence a unique iceoryx2 prefix and
//! unique service names) and a private folder for iceoryx2's files and the configuration, so
//! that tests run in parallel and can check that they left nothing behind.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use shared_types::DeploymentName;

use crate::ipc::iceoryx2_prefix;

static NEXT: AtomicU32 = AtomicU32::new(0);

pub struct TestDeployment {
    pub name: DeploymentName,
    pub dir: PathBuf,
}

impl TestDeployment {
    /// `tag`: a few lowercase letters naming the test, for reading leftovers.
    pub fn new(tag: &str) -> Self {
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let nanos = crate::clock::monotonic_ns() % 1_000_000;
        let tag: String = tag
            .chars()
            .filter(|c| c.is_ascii_lowercase())
            .take(8)
            .collect();
        let name = DeploymentName::new(&format!("t{tag}-{}-{n}-{nanos}", std::process::id()))
            .expect("test deployment names are valid");
        // Short: iceoryx2 event sockets live under this folder and a socket path has at most 107 bytes.
        let dir = std::env::temp_dir().join(format!("pp{}-{n}", std::process::id()));
        std::fs::create_dir_all(dir.join("iceoryx2")).expect("temp dir");
        // The test's installation: the first latch record, never latched, and the keys.
        crate::latch::StopLatch::in_dir(&dir.join("state"))
            .install("test deployment")
            .expect("the test deployment's latch");
        crate::auth::make_keys(&dir.join("keys"), &crate::auth::SIGNERS)
            .expect("the test deployment's keys");
        TestDeployment { name, dir }
    }

    pub fn iceoryx2_root(&self) -> PathBuf {
        self.dir.join("iceoryx2")
    }

    /// The deployment's state folder (its Stop latch).
    pub fn state_dir(&self) -> PathBuf {
        self.dir.join("state")
    }

    /// The control frames' keys of this deployment.
    pub fn key_dir(&self) -> PathBuf {
        self.dir.join("keys")
    }

    /// The key `service` signs with (what a test playing that service needs).
    pub fn key(&self, service: shared_types::ServiceId) -> crate::auth::Key {
        crate::auth::load_key(&self.deployment(), service).expect("the test deployment's key")
    }

    /// The `[deployment]` section of this test deployment.
    pub fn deployment_section(&self) -> String {
        format!(
            "[deployment]\nname = \"{}\"\niceoryx2_root = \"{}\"\nstate_dir = \"{}\"\nkey_dir = \"{}\"\n",
            self.name.as_str(),
            self.iceoryx2_root().display(),
            self.state_dir().display(),
            self.key_dir().display()
        )
    }

    /// Writes `config.toml`: the deployment section followed by `rest`; returns its path.
    pub fn write_config(&self, rest: &str) -> PathBuf {
        self.write_config_with("", rest)
    }

    /// As `write_config`, with more keys of `[deployment]` (`deployment_keys`, TOML lines: a
    /// control rate, a cycle deadline) than the test deployment's own.
    pub fn write_config_with(&self, deployment_keys: &str, rest: &str) -> PathBuf {
        let path = self.dir.join("config.toml");
        std::fs::write(
            &path,
            format!("{}{deployment_keys}\n{rest}", self.deployment_section()),
        )
        .expect("write config");
        path
    }

    pub fn deployment(&self) -> crate::config::Deployment {
        crate::config::Deployment {
            name: self.name.clone(),
            control_rate_hz: 6.0,
            heartbeat_hz: 50.0,
            cycle_deadline: std::time::Duration::from_secs_f64(1.0 / 6.0),
            iceoryx2_root: Some(self.iceoryx2_root()),
            shm_dir: None,
            state_dir: self.state_dir(),
            key_dir: Some(self.key_dir()),
            config_path: self.dir.join("config.toml"),
            topology: None,
        }
    }

    /// Files this deployment's iceoryx2 resources left: shared memory in /dev/shm (the
    /// domain's node counter included, which every node removes once created) and node or
    /// service files under its root. Empty after a clean shutdown and after dead-node cleanup.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let prefix = iceoryx2_prefix(&self.name);
        let mut found = Vec::new();
        collect(Path::new("/dev/shm"), &prefix, &mut found);
        collect(&self.iceoryx2_root(), &prefix, &mut found);
        found
    }

    /// Files in /dev/shm of this deployment that a user other than their owner may write.
    pub fn writable_by_others(&self) -> Vec<PathBuf> {
        use std::os::unix::fs::PermissionsExt;
        let mut found = Vec::new();
        collect(
            Path::new("/dev/shm"),
            &iceoryx2_prefix(&self.name),
            &mut found,
        );
        found.retain(|p| std::fs::metadata(p).is_ok_and(|m| m.permissions().mode() & 0o022 != 0));
        found
    }
}

fn collect(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        if path.is_dir() {
            collect(&path, prefix, found);
        } else if e.file_name().to_string_lossy().contains(prefix) {
            found.push(path);
        }
    }
}

impl Drop for TestDeployment {
    fn drop(&mut self) {
        if let Ok(config) = crate::ipc::iceoryx2_config(&self.deployment()) {
            // SAFETY: the domain is this test's own (unique prefix) and its processes have ended.
            let _ = unsafe {
                iceoryx2::testing::remove_global_mgmt_segment::<crate::ipc::IpcService>(&config)
            };
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
