//! Service (topic) names and service identities, in one place.
//!
//! Every iceoryx2 service of a deployment is named `pointpolicy/<deployment>/<topic>`; the
//! deployment name comes from the configuration, so that parallel tests and two robots on one PC
//! never collide. Each publish-subscribe service has an event service of the same name that
//! wakes its subscribers.

use core::fmt;

/// The publish-subscribe services of the process graph (DESIGN section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    Stereo,
    RobotState,
    Keypoints,
    Action,
    Target,
    Verdict,
    Heartbeat,
    /// The simulator's rendered views (StereoFrame layout), read by the camera's `sim` backend.
    SimStereo,
    /// The simulated hand's state (RobotState layout), read by the bridge's `sim` backend.
    SimRobotState,
    /// The bridge's `sim` backend to the simulator (TargetCommand layout, see `pp_sim::service`).
    SimCommand,
}

impl Topic {
    pub const ALL: [Topic; 10] = [
        Topic::Stereo,
        Topic::RobotState,
        Topic::Keypoints,
        Topic::Action,
        Topic::Target,
        Topic::Verdict,
        Topic::Heartbeat,
        Topic::SimStereo,
        Topic::SimRobotState,
        Topic::SimCommand,
    ];

    pub const fn as_str(self) -> &'static str {
        match self {
            Topic::Stereo => "stereo",
            Topic::RobotState => "robot_state",
            Topic::Keypoints => "keypoints",
            Topic::Action => "action",
            Topic::Target => "target",
            Topic::Verdict => "verdict",
            Topic::Heartbeat => "heartbeat",
            Topic::SimStereo => "sim_stereo",
            Topic::SimRobotState => "sim_robot_state",
            Topic::SimCommand => "sim_command",
        }
    }
}

/// A validated deployment name: 1 to 32 characters of `[a-z0-9_-]`, starting with a letter.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct DeploymentName(String);

impl DeploymentName {
    pub const MAX_LEN: usize = 32;

    pub fn new(name: &str) -> Result<Self, String> {
        let ok_chars = name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-');
        let starts = name.chars().next().is_some_and(|c| c.is_ascii_lowercase());
        if name.is_empty() || name.len() > Self::MAX_LEN || !ok_chars || !starts {
            return Err(format!(
                "a deployment name of 1 to {} characters [a-z0-9_-] starting with a letter, found {name:?}",
                Self::MAX_LEN
            ));
        }
        Ok(DeploymentName(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 service name of `topic` in this deployment.
    pub fn service_name(&self, topic: Topic) -> String {
        format!("pointpolicy/{}/{}", self.0, topic.as_str())
    }
}

impl fmt::Display for DeploymentName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// The services of the process graph, as carried in heartbeats and verdicts.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ServiceId {
    Camera = 1,
    Tracker = 2,
    Policy = 3,
    Controller = 4,
    FrankaBridge = 5,
    Watchdog = 6,
    Sim = 7,
    /// Off the control path: no verdict waits on it.
    Recorder = 8,
    /// Carries frames between the hosts of a deployment (`pp_gateway`); one per host.
    Gateway = 9,
}

impl ServiceId {
    pub const ALL: [ServiceId; 9] = [
        ServiceId::Camera,
        ServiceId::Tracker,
        ServiceId::Policy,
        ServiceId::Controller,
        ServiceId::FrankaBridge,
        ServiceId::Watchdog,
        ServiceId::Sim,
        ServiceId::Recorder,
        ServiceId::Gateway,
    ];

    /// The name of the service: its binary is `pp-<name>`, its unit `pointpolicy-<name>.service`.
    pub const fn as_str(self) -> &'static str {
        match self {
            ServiceId::Camera => "camera",
            ServiceId::Tracker => "tracker",
            ServiceId::Policy => "policy",
            ServiceId::Controller => "controller",
            ServiceId::FrankaBridge => "franka-bridge",
            ServiceId::Watchdog => "watchdog",
            ServiceId::Sim => "sim",
            ServiceId::Recorder => "recorder",
            ServiceId::Gateway => "gateway",
        }
    }

    /// The topics the service publishes and those it reads, with every backend its section
    /// can choose (the simulator's failure frames, the camera's `sim` backend, the bridge's;
    /// not the camera's MCAP replay of robot state, a one-host tool). A deployment on several
    /// hosts derives from it which topics its gateways carry (`pp_runtime::hosts`). The
    /// heartbeat is every service's and is left out.
    pub const fn ports(self) -> Ports {
        use Topic::*;
        let (publishes, reads): (&[Topic], &[Topic]) = match self {
            ServiceId::Camera => (&[Stereo], &[SimStereo, Keypoints]),
            ServiceId::Tracker => (&[Keypoints], &[Stereo, RobotState]),
            ServiceId::Policy => (&[Action], &[Keypoints]),
            ServiceId::Controller => (&[Target], &[Action, Verdict, RobotState]),
            ServiceId::FrankaBridge => {
                (&[RobotState, SimCommand], &[Target, Verdict, SimRobotState])
            }
            ServiceId::Watchdog => (&[Verdict], &[Keypoints, Target, RobotState]),
            ServiceId::Sim => (
                &[SimStereo, SimRobotState],
                &[SimCommand, Keypoints, Action],
            ),
            ServiceId::Recorder => (
                &[],
                &[Stereo, Keypoints, Action, Target, Verdict, RobotState],
            ),
            ServiceId::Gateway => (&[], &[]),
        };
        Ports { publishes, reads }
    }

    pub fn from_name(name: &str) -> Option<ServiceId> {
        ServiceId::ALL.into_iter().find(|s| s.as_str() == name)
    }
}

impl TryFrom<u32> for ServiceId {
    type Error = crate::frames::UnknownWireValue;
    fn try_from(value: u32) -> Result<Self, Self::Error> {
        ServiceId::ALL
            .into_iter()
            .find(|s| *s as u32 == value)
            .ok_or(crate::frames::UnknownWireValue {
                what: "ServiceId",
                value,
            })
    }
}

/// What a service publishes and reads ([`ServiceId::ports`]).
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    pub publishes: &'static [Topic],
    pub reads: &'static [Topic],
}

impl fmt::Display for ServiceId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_names_live_under_the_deployment() {
        let d = DeploymentName::new("robot-a").unwrap();
        assert_eq!(
            d.service_name(Topic::Keypoints),
            "pointpolicy/robot-a/keypoints"
        );
        let other = DeploymentName::new("robot-b").unwrap();
        assert_ne!(
            d.service_name(Topic::Stereo),
            other.service_name(Topic::Stereo)
        );
    }

    #[test]
    fn bad_deployment_names_are_refused() {
        for bad in ["", "Robot", "1abc", "a/b", "a b", &"x".repeat(33)] {
            assert!(DeploymentName::new(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn service_ids_round_trip() {
        for s in ServiceId::ALL {
            assert_eq!(ServiceId::try_from(s as u32), Ok(s));
            assert_eq!(ServiceId::from_name(s.as_str()), Some(s));
        }
        assert!(ServiceId::try_from(0).is_err());
    }
}
