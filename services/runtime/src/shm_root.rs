//! A deployment's own shared memory (`[deployment] shm_dir`).
//!
//! iceoryx2 0.10 keeps every data segment in `/dev/shm` (POSIX `shm_open`), where any local
//! user may create names. A user who creates the deployment's names first holds its services
//! hostage: their start fails, or finds a segment that user can write. With `shm_dir` set,
//! the deployment's processes see that folder (mode 0700, the services' user's) as
//! `/dev/shm` in their mount namespace, and no other user can create or open a name in it:
//!
//! - under systemd, each unit binds it there (`BindPaths=/run/pointpolicy/shm:/dev/shm`);
//! - the launcher's `run` and `reset`, run as root, bind it themselves in a mount namespace of
//!   their own ([`enter`]) before anything else starts, and the services `run` starts inherit
//!   it.
//!
//! Every service checks the binding when it opens its ports ([`check`]): one whose `/dev/shm`
//! is another folder would split the deployment in two (a bridge that sees no verdict holds,
//! but nothing says why), so it refuses to start and says so.

use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::MetadataExt;
use std::path::Path;

use crate::config::{ConfigError, Deployment};
use crate::error::{Result, RuntimeError};

const HOST_SHM: &str = "/dev/shm";

fn config_error(d: &Deployment, message: String) -> RuntimeError {
    RuntimeError::Config(ConfigError {
        path: d.config_path.clone(),
        key: Some("deployment.shm_dir".into()),
        message,
    })
}

/// Whether `/dev/shm` is `dir` here (the same folder, by device and inode).
fn bound(dir: &Path) -> std::io::Result<bool> {
    let shm = std::fs::metadata(HOST_SHM)?;
    let own = std::fs::metadata(dir)?;
    Ok(shm.dev() == own.dev() && shm.ino() == own.ino())
}

/// Refuses a `shm_dir` that is not `/dev/shm` here, or that another user may write into.
/// Nothing to check where the deployment names none.
pub fn check(d: &Deployment) -> Result<()> {
    let Some(dir) = &d.shm_dir else {
        return Ok(());
    };
    let meta =
        std::fs::metadata(dir).map_err(|e| config_error(d, format!("{}: {e}", dir.display())))?;
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    if meta.uid() != euid || meta.mode() & 0o077 != 0 {
        return Err(config_error(
            d,
            format!(
                "{} is mode {:04o} of uid {}: expected mode 0700 of this process's user (uid {euid}), \
                 so that no other user creates names in it",
                dir.display(),
                meta.mode() & 0o7777,
                meta.uid()
            ),
        ));
    }
    match bound(dir) {
        Ok(true) => Ok(()),
        Ok(false) => Err(config_error(
            d,
            format!(
                "{HOST_SHM} is not {} in this process: start it under its unit \
                 (BindPaths={}:{HOST_SHM}) or under `pointpolicy run` as root",
                dir.display(),
                dir.display()
            ),
        )),
        Err(e) => Err(config_error(d, format!("{HOST_SHM}: {e}"))),
    }
}

/// Binds the deployment's `shm_dir` over `/dev/shm` in a mount namespace of this process's
/// own, which the processes it starts inherit. For root's tools (`pointpolicy run` and
/// `reset` under sudo); must run before the process starts a thread (a mount namespace is
/// per thread until then). A no-op where `/dev/shm` is already the folder or none is named.
pub fn enter(d: &Deployment) -> Result<()> {
    let Some(dir) = &d.shm_dir else {
        return Ok(());
    };
    if bound(dir).map_err(|e| config_error(d, format!("{}: {e}", dir.display())))? {
        return Ok(());
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err(config_error(
            d,
            format!(
                "{HOST_SHM} is not {}: run as root (sudo), or under the units",
                dir.display()
            ),
        ));
    }
    let threads = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Threads:"))
                .and_then(|n| n.trim().parse::<u32>().ok())
        });
    if threads != Some(1) {
        return Err(RuntimeError::Service(format!(
            "shm_root::enter: called with {threads:?} threads; it must come first in main"
        )));
    }
    let os_error = |what: &str| RuntimeError::Io {
        path: dir.clone(),
        source: std::io::Error::other(format!("{what}: {}", std::io::Error::last_os_error())),
    };
    let source = CString::new(dir.as_os_str().as_bytes())
        .map_err(|_| config_error(d, "the path holds a NUL byte".into()))?;
    let target = CString::new(HOST_SHM).expect("no NUL");
    let root = CString::new("/").expect("no NUL");
    // SAFETY: plain system calls on NUL-terminated strings that outlive them; the process is
    // single-threaded (checked above), so the namespace is the whole process's.
    unsafe {
        if libc::unshare(libc::CLONE_NEWNS) != 0 {
            return Err(os_error("unshare(CLONE_NEWNS)"));
        }
        // The host's mounts stay the host's: nothing mounted here propagates back.
        if libc::mount(
            std::ptr::null(),
            root.as_ptr(),
            std::ptr::null(),
            libc::MS_REC | libc::MS_PRIVATE,
            std::ptr::null(),
        ) != 0
        {
            return Err(os_error("making / private"));
        }
        if libc::mount(
            source.as_ptr(),
            target.as_ptr(),
            std::ptr::null(),
            libc::MS_BIND,
            std::ptr::null(),
        ) != 0
        {
            return Err(os_error("binding it over /dev/shm"));
        }
    }
    Ok(())
}

/// Becomes the user and group that own `dir` (the deployment's state folder), dropping root:
/// what a root tool then creates in shared memory (its ports, their connections) belongs to
/// the services' user, who must open it. A no-op where this process already is that user.
pub fn become_owner_of(dir: &Path) -> Result<()> {
    let meta = std::fs::metadata(dir).map_err(|e| RuntimeError::Io {
        path: dir.to_owned(),
        source: e,
    })?;
    // SAFETY: getuid/getgid have no preconditions.
    let (uid, gid) = unsafe { (libc::geteuid(), libc::getegid()) };
    if meta.uid() == uid && meta.gid() == gid {
        return Ok(());
    }
    // SAFETY: plain system calls; the order (groups, gid, then uid) keeps the right to make
    // each until the last.
    let ok = unsafe {
        libc::setgroups(0, std::ptr::null()) == 0
            && libc::setgid(meta.gid()) == 0
            && libc::setuid(meta.uid()) == 0
    };
    if !ok {
        return Err(RuntimeError::Io {
            path: dir.to_owned(),
            source: std::io::Error::other(format!(
                "becoming its owner (uid {}, gid {}): {}",
                meta.uid(),
                meta.gid(),
                std::io::Error::last_os_error()
            )),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::TestDeployment;

    fn with_shm_dir(t: &TestDeployment, dir: &Path) -> Deployment {
        Deployment {
            shm_dir: Some(dir.to_owned()),
            ..t.deployment()
        }
    }

    #[test]
    fn a_shm_dir_that_is_not_dev_shm_here_is_refused_naming_the_key() {
        let t = TestDeployment::new("shmchk");
        let dir = t.dir.join("shm");
        std::fs::create_dir(&dir).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let e = check(&with_shm_dir(&t, &dir)).unwrap_err().to_string();
        assert!(e.contains("deployment.shm_dir"), "{e}");
        assert!(e.contains("/dev/shm is not"), "{e}");
    }

    #[test]
    fn a_shm_dir_other_users_may_write_into_is_refused() {
        let t = TestDeployment::new("shmmode");
        let dir = t.dir.join("shm");
        std::fs::create_dir(&dir).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o1777)).unwrap();
        let e = check(&with_shm_dir(&t, &dir)).unwrap_err().to_string();
        assert!(e.contains("expected mode 0700"), "{e}");
    }

    #[test]
    fn no_shm_dir_is_the_hosts_dev_shm() {
        let t = TestDeployment::new("shmnone");
        check(&t.deployment()).unwrap();
        enter(&t.deployment()).unwrap();
    }
}
