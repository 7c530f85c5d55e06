//! Two hosts on one machine: two network namespaces joined by a veth pair, with addresses of
//! the test's own on it (10.201.x.1 and .2/30, x from the process id) and nothing else: no route
//! out, only the loopback and the pair. Made with iproute2 as root; everything is removed when
//! the value is dropped (deleting a namespace deletes its end of the pair, and the pair).
//!
//! A host may also be given a clock of its own: [`TwoHosts::command`] runs a program in the
//! namespace under a new time namespace whose `CLOCK_MONOTONIC` is ahead by `offset_s`, as a
//! second machine's is (its own boot).
//!
//! And a cell's certificates ([`Certificates`]): a CA and a certificate per host (common name
//! the host's name, its address as subject alternative name), made with `openssl`.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Why two hosts cannot be made here.
pub fn unavailable() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root: network namespaces need CAP_SYS_ADMIN".into());
    }
    let probe = format!("ppprobe{}", std::process::id());
    let made = Command::new("ip").args(["netns", "add", &probe]).output();
    match made {
        Ok(o) if o.status.success() => {
            let _ = Command::new("ip").args(["netns", "del", &probe]).output();
            None
        }
        Ok(o) => Some(format!(
            "ip netns add: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Some(format!("ip: {e}")),
    }
}

/// Two namespaces, `a` and `b`, joined by a veth pair.
pub struct TwoHosts {
    pub ns: [String; 2],
    pub veth: [String; 2],
    pub addr: [String; 2],
}

fn ip(args: &[&str]) {
    let o = Command::new("ip").args(args).output().expect("run ip");
    assert!(
        o.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
}

impl TwoHosts {
    /// `tag`: up to 4 letters naming the test (interface names have at most 15 characters).
    pub fn new(tag: &str) -> TwoHosts {
        let pid = std::process::id();
        let tag: String = tag.chars().take(4).collect();
        let ns = [format!("pp{tag}{pid}a"), format!("pp{tag}{pid}b")];
        let veth = [
            format!("v{tag}{}a", pid % 100_000),
            format!("v{tag}{}b", pid % 100_000),
        ];
        // A /30 of the test's own: 10.201.<pid>.0, hosts .1 and .2.
        let net = format!("10.201.{}.{}", (pid / 64) % 256, (pid % 64) * 4);
        let base: Vec<u32> = net.split('.').map(|p| p.parse().unwrap()).collect();
        let addr = [1, 2].map(|h| format!("{}.{}.{}.{}", base[0], base[1], base[2], base[3] + h));
        let hosts = TwoHosts { ns, veth, addr };
        for n in &hosts.ns {
            let _ = Command::new("ip").args(["netns", "del", n]).output();
            ip(&["netns", "add", n]);
            ip(&["-n", n, "link", "set", "lo", "up"]);
        }
        ip(&[
            "link",
            "add",
            &hosts.veth[0],
            "netns",
            &hosts.ns[0],
            "type",
            "veth",
            "peer",
            "name",
            &hosts.veth[1],
            "netns",
            &hosts.ns[1],
        ]);
        for i in 0..2 {
            ip(&[
                "-n",
                &hosts.ns[i],
                "addr",
                "add",
                &format!("{}/30", hosts.addr[i]),
                "dev",
                &hosts.veth[i],
            ]);
            ip(&["-n", &hosts.ns[i], "link", "set", &hosts.veth[i], "up"]);
        }
        hosts
    }

    /// `program` run on host `i`; with `clock_offset_s`, under a clock that far ahead.
    pub fn command(&self, i: usize, clock_offset_s: Option<u64>, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns[i]]);
        if let Some(s) = clock_offset_s {
            // Its child (the program) gets SIGTERM if unshare dies first.
            c.args([
                "unshare",
                "--time",
                "--fork",
                "--kill-child=SIGTERM",
                "--monotonic",
            ]);
            c.arg(s.to_string());
        }
        c.arg(program);
        c
    }

    /// Takes host `i`'s end of the pair down (a cable pulled) or up again.
    pub fn set_link(&self, i: usize, up: bool) {
        ip(&[
            "-n",
            &self.ns[i],
            "link",
            "set",
            &self.veth[i],
            if up { "up" } else { "down" },
        ]);
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for n in &self.ns {
            let _ = Command::new("ip").args(["netns", "del", n]).output();
        }
    }
}

/// A cell's certificates, PEM files in `dir`: `ca.pem`, and `<host>.pem`, `<host>.key` per host.
pub struct Certificates {
    pub dir: PathBuf,
}

fn openssl(dir: &Path, args: &[&str]) {
    let o = Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run openssl");
    assert!(
        o.status.success(),
        "openssl {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
}

impl Certificates {
    /// A CA named `ca_name` in `dir`, and a certificate it signs for each `(host, address)`.
    pub fn make(dir: &Path, ca_name: &str, hosts: &[(&str, &str)]) -> Certificates {
        std::fs::create_dir_all(dir).unwrap();
        openssl(
            dir,
            &[
                "req",
                "-x509",
                "-newkey",
                "ec",
                "-pkeyopt",
                "ec_paramgen_curve:P-256",
                "-nodes",
                "-keyout",
                "ca.key",
                "-out",
                "ca.pem",
                "-days",
                "2",
                "-subj",
                &format!("/CN={ca_name}"),
            ],
        );
        for (host, address) in hosts {
            let ext = format!("{host}.ext");
            std::fs::write(
                dir.join(&ext),
                format!(
                    "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n\
                     extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=IP:{address}\n"
                ),
            )
            .unwrap();
            openssl(
                dir,
                &[
                    "req",
                    "-newkey",
                    "ec",
                    "-pkeyopt",
                    "ec_paramgen_curve:P-256",
                    "-nodes",
                    "-keyout",
                    &format!("{host}.key"),
                    "-out",
                    &format!("{host}.csr"),
                    "-subj",
                    &format!("/CN={host}"),
                ],
            );
            openssl(
                dir,
                &[
                    "x509",
                    "-req",
                    "-in",
                    &format!("{host}.csr"),
                    "-CA",
                    "ca.pem",
                    "-CAkey",
                    "ca.key",
                    "-CAcreateserial",
                    "-out",
                    &format!("{host}.pem"),
                    "-days",
                    "2",
                    "-extfile",
                    &ext,
                ],
            );
        }
        Certificates {
            dir: dir.to_owned(),
        }
    }

    pub fn ca(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }
    pub fn certificate(&self, host: &str) -> PathBuf {
        self.dir.join(format!("{host}.pem"))
    }
    pub fn private_key(&self, host: &str) -> PathBuf {
        self.dir.join(format!("{host}.key"))
    }
}
