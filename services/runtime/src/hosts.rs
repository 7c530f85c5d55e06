//! A deployment on several hosts (`[hosts.<name>]`): which host runs which service, and so
//! which topics the hosts' gateways carry between them.
//!
//! ```toml
//! [hosts.perception]                 # the GPU box: cameras and key points
//! services = ["sim", "camera", "tracker"]
//! address = "10.77.0.1:7447"         # where its gateway listens
//! [hosts.control]                    # the robot PC
//! services = ["watchdog", "franka-bridge", "controller", "policy"]
//! address = "10.77.0.2:7447"
//! ```
//!
//! One file describes the whole cell; each host starts its own part (`pointpolicy run --host
//! NAME`, or the units with `POINTPOLICY_HOST` in their environment), and every process reads
//! which host it is on from [`HOST_ENV`]. A host's section may give it its own `iceoryx2_root`,
//! `shm_dir` and `state_dir`: two hosts of one machine (the tests' network namespaces) share no
//! file. Which topics cross is derived from [`ServiceId::ports`], never listed by hand: a topic
//! crosses from the host of its publisher to every other host where a service reads it. A
//! heartbeat crosses from every host to every other.

use std::path::PathBuf;

use serde::Deserialize;
use shared_types::ServiceId;
use shared_types::names::Topic;

use crate::config::{ConfigError, FieldError, Validate};

/// The environment variable that names the host a process runs on.
pub const HOST_ENV: &str = "POINTPOLICY_HOST";

/// The longest host name: it is part of every key expression and of the hosts' certificates.
const MAX_NAME: usize = 32;

/// One `[hosts.<name>]` section.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostSection {
    /// The services this host runs, in start order (as `[launcher] services`).
    pub services: Vec<String>,
    /// `ip:port` where this host's gateway listens for its peers.
    pub address: String,
    /// This host's own iceoryx2 root, `/dev/shm` folder and state folder, instead of
    /// `[deployment]`'s.
    #[serde(default)]
    pub iceoryx2_root: Option<PathBuf>,
    #[serde(default)]
    pub shm_dir: Option<PathBuf>,
    #[serde(default)]
    pub state_dir: Option<PathBuf>,
    /// The host's TLS certificate (PEM, its common name the host's name) and private key,
    /// with which its gateway proves itself to its peers.
    #[serde(default)]
    pub certificate: Option<PathBuf>,
    #[serde(default)]
    pub private_key: Option<PathBuf>,
}

/// A host of the cell, validated.
#[derive(Debug, Clone)]
pub struct Host {
    pub name: String,
    pub services: Vec<ServiceId>,
    pub address: std::net::SocketAddr,
    pub section: HostSection,
}

/// Which way a topic crosses at one host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Published here, read on the peer.
    Out,
    /// Published on the peer, read here.
    In,
}

/// One topic carried between this host and one peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crossing {
    pub topic: Topic,
    pub direction: Direction,
    /// Index of the peer in [`Topology::hosts`].
    pub peer: usize,
}

/// The cell's hosts and which of them this process runs on.
#[derive(Debug, Clone)]
pub struct Topology {
    pub hosts: Vec<Host>,
    pub local: usize,
}

impl Topology {
    /// The hosts of `table` (the file's `hosts` value) with `local` this one's name.
    pub fn parse(
        path: &std::path::Path,
        table: &toml::Value,
        local: Option<&str>,
    ) -> Result<Topology, ConfigError> {
        let error = |key: String, message: String| ConfigError {
            path: path.to_owned(),
            key: Some(key),
            message,
        };
        let toml::Value::Table(t) = table else {
            return Err(error(
                "hosts".into(),
                "expected a table of [hosts.<name>] sections".into(),
            ));
        };
        if t.len() < 2 {
            return Err(error(
                "hosts".into(),
                format!("expected two hosts or more, found {}", t.len()),
            ));
        }
        let mut hosts = Vec::new();
        for (name, value) in t {
            let key = format!("hosts.{name}");
            let ok_name = !name.is_empty()
                && name.len() <= MAX_NAME
                && name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-');
            if !ok_name {
                return Err(error(
                    key,
                    format!("expected a host name of 1 to {MAX_NAME} characters [a-z0-9-]"),
                ));
            }
            let section: HostSection =
                serde_path_to_error::deserialize(value.clone()).map_err(|e| {
                    let sub = e.path().to_string();
                    let inner = e.inner().to_string();
                    let message = inner.lines().next().unwrap_or_default().to_owned();
                    if sub == "." || sub.is_empty() {
                        error(key.clone(), message)
                    } else {
                        error(format!("{key}.{sub}"), message)
                    }
                })?;
            section
                .validate()
                .map_err(|e| error(format!("{key}.{}", e.key), e.message))?;
            hosts.push(Host {
                name: name.clone(),
                services: section
                    .services
                    .iter()
                    .map(|s| ServiceId::from_name(s).expect("validated"))
                    .collect(),
                address: section.address.parse().expect("validated"),
                section,
            });
        }
        for (i, h) in hosts.iter().enumerate() {
            for s in &h.services {
                if let Some(other) = hosts[..i].iter().find(|o| o.services.contains(s)) {
                    return Err(error(
                        format!("hosts.{}.services", h.name),
                        format!(
                            "{s} runs on host {} already: one host per service",
                            other.name
                        ),
                    ));
                }
            }
        }
        for topic in Topic::ALL {
            let publishers: Vec<&Host> = hosts
                .iter()
                .filter(|h| {
                    h.services
                        .iter()
                        .any(|s| s.ports().publishes.contains(&topic))
                })
                .collect();
            if publishers.len() > 1 {
                return Err(error(
                    "hosts".into(),
                    format!(
                        "topic {} would be published on hosts {} and {}: its publishers must share a host",
                        topic.as_str(),
                        publishers[0].name,
                        publishers[1].name
                    ),
                ));
            }
        }
        let names: Vec<&str> = hosts.iter().map(|h| h.name.as_str()).collect();
        let Some(local) = local else {
            return Err(error(
                "hosts".into(),
                format!(
                    "the deployment runs on hosts {}: say which this is with --host NAME or {HOST_ENV}",
                    names.join(", ")
                ),
            ));
        };
        let local = names.iter().position(|n| *n == local).ok_or_else(|| {
            error(
                "hosts".into(),
                format!(
                    "this process runs on host {local:?} ({HOST_ENV}), which is not one of {}",
                    names.join(", ")
                ),
            )
        })?;
        Ok(Topology { hosts, local })
    }

    pub fn local(&self) -> &Host {
        &self.hosts[self.local]
    }

    /// The host that runs `service`, if any does.
    pub fn host_of(&self, service: ServiceId) -> Option<usize> {
        self.hosts
            .iter()
            .position(|h| h.services.contains(&service))
    }

    /// The indices of the other hosts.
    pub fn peers(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.hosts.len()).filter(move |&i| i != self.local)
    }

    /// The topics carried between this host and its peers (the heartbeat both ways with every
    /// peer), in [`Topic::ALL`]'s order.
    pub fn crossings(&self) -> Vec<Crossing> {
        let runs = |host: usize, pick: fn(ServiceId) -> &'static [Topic], topic: Topic| {
            self.hosts[host]
                .services
                .iter()
                .any(|s| pick(*s).contains(&topic))
        };
        let publishes = |s: ServiceId| s.ports().publishes;
        let reads = |s: ServiceId| s.ports().reads;
        let mut out = Vec::new();
        for topic in Topic::ALL {
            for peer in self.peers() {
                if topic == Topic::Heartbeat {
                    out.push(Crossing {
                        topic,
                        direction: Direction::Out,
                        peer,
                    });
                    out.push(Crossing {
                        topic,
                        direction: Direction::In,
                        peer,
                    });
                    continue;
                }
                if runs(self.local, publishes, topic) && runs(peer, reads, topic) {
                    out.push(Crossing {
                        topic,
                        direction: Direction::Out,
                        peer,
                    });
                }
                if runs(peer, publishes, topic) && runs(self.local, reads, topic) {
                    out.push(Crossing {
                        topic,
                        direction: Direction::In,
                        peer,
                    });
                }
            }
        }
        out
    }
}

impl Validate for HostSection {
    fn validate(&self) -> Result<(), FieldError> {
        if self.services.is_empty() {
            return Err(FieldError::new("services", "expected one service or more"));
        }
        for (i, s) in self.services.iter().enumerate() {
            match ServiceId::from_name(s) {
                None | Some(ServiceId::Gateway) => {
                    return Err(FieldError::new(
                        format!("services[{i}]"),
                        format!(
                            "expected a service name (camera, tracker, policy, controller, franka-bridge, watchdog, sim, recorder), found {s:?}"
                        ),
                    ));
                }
                Some(_) => {}
            }
        }
        if self.address.parse::<std::net::SocketAddr>().is_err() {
            return Err(FieldError::new(
                "address",
                format!("expected ip:port, found {:?}", self.address),
            ));
        }
        if let Some(p) = &self.shm_dir
            && !p.is_absolute()
        {
            return Err(FieldError::new(
                "shm_dir",
                format!(
                    "expected an absolute path, found {:?}",
                    p.display().to_string()
                ),
            ));
        }
        if self.certificate.is_some() != self.private_key.is_some() {
            return Err(FieldError::new(
                "certificate",
                "expected both certificate and private_key, or neither",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CELL: &str = r#"
[perception]
services = ["sim", "camera", "tracker"]
address = "10.77.0.1:7447"
[control]
services = ["watchdog", "franka-bridge", "controller", "policy"]
address = "10.77.0.2:7447"
"#;

    fn topology(text: &str, local: Option<&str>) -> Result<Topology, ConfigError> {
        let v: toml::Value = toml::Value::Table(text.parse().unwrap());
        Topology::parse(std::path::Path::new("cell.toml"), &v, local)
    }

    #[test]
    fn crossings_follow_who_publishes_and_who_reads() {
        let control = topology(CELL, Some("control")).unwrap();
        let got: Vec<(Topic, Direction)> = control
            .crossings()
            .iter()
            .map(|c| (c.topic, c.direction))
            .collect();
        use Direction::*;
        assert_eq!(
            got,
            vec![
                (Topic::RobotState, Out),
                (Topic::Keypoints, In),
                // The simulator's picture of a failed episode draws the predicted chunk.
                (Topic::Action, Out),
                (Topic::Heartbeat, Out),
                (Topic::Heartbeat, In),
                (Topic::SimRobotState, In),
                (Topic::SimCommand, Out),
            ]
        );
        // No pixels cross: the camera and the tracker share a host.
        let perception = topology(CELL, Some("perception")).unwrap();
        assert!(
            perception
                .crossings()
                .iter()
                .all(|c| c.topic != Topic::Stereo)
        );
        // Hosts in name order.
        assert_eq!(perception.host_of(ServiceId::Watchdog), Some(0));
    }

    #[test]
    fn a_cell_that_cannot_work_is_refused_by_key() {
        let e = topology(CELL, None).unwrap_err();
        assert!(e.to_string().contains("--host NAME"), "{e}");
        let e = topology(CELL, Some("gpu")).unwrap_err();
        assert!(e.to_string().contains("\"gpu\""), "{e}");
        let twice = CELL.replace("\"policy\"]", "\"policy\", \"tracker\"]");
        let e = topology(&twice, Some("control")).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("hosts.perception.services"), "{e}");
        let bad = CELL.replace("10.77.0.2:7447", "control-pc");
        let e = topology(&bad, Some("control")).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("hosts.control.address"), "{e}");
        let typo = CELL.replace("address = \"10.77.0.1:7447\"", "adress = \"x\"");
        let e = topology(&typo, Some("control")).unwrap_err();
        assert_eq!(e.key.as_deref(), Some("hosts.perception.adress"), "{e}");
    }
}
