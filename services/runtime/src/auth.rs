//! Who may move the arm: the frames that do (`SafetyVerdict`, `TargetCommand`), and the
//! heartbeats the watchdog judges by, carry a MAC under their publisher's key (HMAC-SHA256 of every byte before the `mac` field, its first 16
//! bytes), so that another process of the services' user, which can write into their shared
//! memory, cannot forge one. One key per deployment and publisher, `<key_dir>/<service>.key`
//! (32 bytes, from the kernel's random source): every service signs its heartbeats, the
//! watchdog its verdicts, the controller its commands; the watchdog, the controller and the
//! bridge hold the keys they verify with. Under systemd the
//! files come through `LoadCredential=` (readable by that unit alone); the launcher makes a
//! set for each run; a test deployment makes its own.
//!
//! A replay of a genuine frame is refused by its sequence number (it must grow within its
//! publisher's epoch), which the MAC covers.

use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use hmac::{Hmac, Mac as _};
use sha2::Sha256;
use shared_types::{Heartbeat, Mac, PlainData, SafetyVerdict, ServiceId, TargetCommand};

use crate::config::{ConfigError, Deployment};

/// Bytes of a key.
pub const KEY_LEN: usize = 32;

/// The publishers whose frames are signed: every service signs its heartbeats; the watchdog
/// its verdicts too, the controller its commands.
pub const SIGNERS: [ServiceId; ServiceId::ALL.len()] = ServiceId::ALL;

/// A frame with a MAC as its last field.
pub trait Signed: PlainData {
    fn mac(&self) -> &Mac;
    fn mac_mut(&mut self) -> &mut Mac;
}

impl Signed for SafetyVerdict {
    fn mac(&self) -> &Mac {
        &self.mac
    }
    fn mac_mut(&mut self) -> &mut Mac {
        &mut self.mac
    }
}

impl Signed for Heartbeat {
    fn mac(&self) -> &Mac {
        &self.mac
    }
    fn mac_mut(&mut self) -> &mut Mac {
        &mut self.mac
    }
}

impl Signed for TargetCommand {
    fn mac(&self) -> &Mac {
        &self.mac
    }
    fn mac_mut(&mut self) -> &mut Mac {
        &mut self.mac
    }
}

/// One publisher's key.
#[derive(Clone)]
pub struct Key {
    bytes: [u8; KEY_LEN],
}

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(..)")
    }
}

/// The bytes a frame's MAC covers: all before the `mac` field, which is last (the layout has
/// no padding: `shared_types::layout`).
fn covered<T: Signed>(frame: &T) -> &[u8] {
    let size = std::mem::size_of::<T>() - std::mem::size_of::<Mac>();
    &shared_types::bytes_of(frame)[..size]
}

impl Key {
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Key {
        Key { bytes }
    }

    fn tag<T: Signed>(&self, frame: &T) -> Mac {
        let mut h = <Hmac<Sha256>>::new_from_slice(&self.bytes).expect("HMAC takes any key");
        h.update(covered(frame));
        let full = h.finalize().into_bytes();
        let mut mac = [0u8; 16];
        mac.copy_from_slice(&full[..16]);
        mac
    }

    /// Writes `frame`'s MAC. No allocation.
    pub fn sign<T: Signed>(&self, frame: &mut T) {
        *frame.mac_mut() = self.tag(frame);
    }

    /// Whether `frame` carries this key's MAC (compared in constant time).
    pub fn verify<T: Signed>(&self, frame: &T) -> bool {
        let want = self.tag(frame);
        want.iter()
            .zip(frame.mac())
            .fold(0u8, |d, (a, b)| d | (a ^ b))
            == 0
    }
}

/// The key file of `service` under `dir`.
pub fn key_path(dir: &Path, service: ServiceId) -> PathBuf {
    dir.join(format!("{}.key", service.as_str()))
}

/// The key of `service` in `deployment`'s key folder: a configuration mistake (naming the file)
/// where there is no folder, no file or not 32 bytes.
pub fn load_key(deployment: &Deployment, service: ServiceId) -> Result<Key, ConfigError> {
    let error = |path: PathBuf, message: String| ConfigError {
        path,
        key: Some("deployment.key_dir".into()),
        message,
    };
    let Some(dir) = &deployment.key_dir else {
        return Err(error(
            deployment.config_path.clone(),
            format!(
                "no key folder for the {} key: set [deployment] key_dir, or run under systemd's LoadCredential= or the launcher",
                service.as_str()
            ),
        ));
    };
    let path = key_path(dir, service);
    let bytes =
        std::fs::read(&path).map_err(|e| error(path.clone(), format!("cannot read: {e}")))?;
    let bytes: [u8; KEY_LEN] = bytes.try_into().map_err(|b: Vec<u8>| {
        error(
            path.clone(),
            format!("expected a key of {KEY_LEN} bytes, found {}", b.len()),
        )
    })?;
    Ok(Key::from_bytes(bytes))
}

/// Writes a fresh key for each of `services` into `dir` (created 0700; each file 0600), where
/// none is there yet. A key appears whole or not at all (written aside, then linked into
/// place), so that two launchers making one folder's keys at once (two hosts of one machine)
/// share one set and no service reads half a key.
pub fn make_keys(dir: &Path, services: &[ServiceId]) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::set_permissions(dir, std::os::unix::fs::PermissionsExt::from_mode(0o700))?;
    for &s in services {
        let path = key_path(dir, s);
        if path.exists() {
            continue;
        }
        let mut bytes = [0u8; KEY_LEN];
        std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
        let aside = dir.join(format!(".{}.key.{}", s.as_str(), std::process::id()));
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(&aside)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
        let linked = std::fs::hard_link(&aside, &path);
        std::fs::remove_file(&aside)?;
        match linked {
            // Another process's key came first: that one stands.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            other => other?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn verdict() -> SafetyVerdict {
        SafetyVerdict {
            seq: 7,
            epoch: 1,
            t_ns: 1000,
            cycle_id: 3,
            state: 0,
            reason: 0,
            source: 0,
            _reserved: 0,
            mac: [0; 16],
        }
    }

    #[test]
    fn a_signed_frame_verifies_and_any_change_or_another_key_does_not() {
        let key = Key::from_bytes([7; KEY_LEN]);
        let mut v = verdict();
        assert!(!key.verify(&v), "unsigned");
        key.sign(&mut v);
        assert!(key.verify(&v));
        let mut changed = v;
        changed.state = 2;
        assert!(!key.verify(&changed), "a field changed after signing");
        let mut replay = v;
        replay.seq = 8;
        assert!(!key.verify(&replay), "the sequence is covered");
        assert!(!Key::from_bytes([8; KEY_LEN]).verify(&v), "another key");
    }

    #[test]
    fn keys_are_made_once_private_and_read_back_exactly() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("pp-keys-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        make_keys(&dir, &SIGNERS).unwrap();
        let first = std::fs::read(key_path(&dir, ServiceId::Watchdog)).unwrap();
        make_keys(&dir, &SIGNERS).unwrap();
        assert_eq!(
            std::fs::read(key_path(&dir, ServiceId::Watchdog)).unwrap(),
            first,
            "kept"
        );
        let mode = std::fs::metadata(key_path(&dir, ServiceId::Controller))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
        std::fs::write(key_path(&dir, ServiceId::Controller), b"short").unwrap();
        let d = Deployment {
            key_dir: Some(dir.clone()),
            ..crate::testing::TestDeployment::new("keys").deployment()
        };
        let e = load_key(&d, ServiceId::Controller).unwrap_err().to_string();
        assert!(
            e.contains("controller.key") && e.contains("32 bytes"),
            "{e}"
        );
        assert!(load_key(&d, ServiceId::Watchdog).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
