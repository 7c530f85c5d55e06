//! An ideal arm: the end effector moves straight toward its target at no more than the
//! configured linear and angular speed, the gripper at a fixed finger speed. No dynamics, no
//! contacts: it exists so that the pipeline, the watchdog and the bridge's own logic run end to
//! end without a robot or the simulator. Joint values are not modelled (reported as zero).

use nalgebra::{Isometry3, Translation3};

use crate::{Measured, Motion, RobotBackend};

/// Franka Hand finger stroke: 0 to 0.08 m between the fingers (Franka Hand datasheet).
pub const HAND_MAX_WIDTH_M: f64 = 0.08;

pub struct LoopbackArm {
    ee: Isometry3<f64>,
    width_m: f64,
    last_ns: Option<u64>,
    max_speed_m_s: f64,
    max_rate_rad_s: f64,
    finger_speed_m_s: f64,
}

impl LoopbackArm {
    pub fn new(home: Isometry3<f64>, max_speed_m_s: f64, max_rate_rad_s: f64) -> Self {
        LoopbackArm {
            ee: home,
            width_m: HAND_MAX_WIDTH_M,
            last_ns: None,
            max_speed_m_s,
            max_rate_rad_s,
            finger_speed_m_s: 0.1,
        }
    }
}

impl RobotBackend for LoopbackArm {
    fn step(&mut self, now_ns: u64, motion: &Motion) -> Measured {
        let dt = self
            .last_ns
            .map(|t| now_ns.saturating_sub(t) as f64 * 1e-9)
            .unwrap_or(0.0);
        self.last_ns = Some(now_ns);
        if let Motion::Follow {
            target,
            gripper_close,
            ..
        } = motion
        {
            let d = target.translation.vector - self.ee.translation.vector;
            let max = self.max_speed_m_s * dt;
            let step = if d.norm() > max {
                d * (max / d.norm())
            } else {
                d
            };
            let angle = self.ee.rotation.angle_to(&target.rotation);
            let max_a = self.max_rate_rad_s * dt;
            let rot = if angle > max_a {
                self.ee
                    .rotation
                    .try_slerp(&target.rotation, max_a / angle, 1e-9)
                    .unwrap_or(self.ee.rotation)
            } else {
                target.rotation
            };
            self.ee =
                Isometry3::from_parts(Translation3::from(self.ee.translation.vector + step), rot);
            let goal = if *gripper_close {
                0.0
            } else {
                HAND_MAX_WIDTH_M
            };
            let dw = (goal - self.width_m)
                .clamp(-self.finger_speed_m_s * dt, self.finger_speed_m_s * dt);
            self.width_m += dw;
        }
        Measured {
            ee: self.ee,
            q_rad: [0.0; 7],
            dq_rad_s: [0.0; 7],
            gripper_width_m: self.width_m,
            gripper_grasped: false,
            error_flags: 0,
        }
    }

    fn name(&self) -> &'static str {
        "loopback"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn follows_at_no_more_than_the_speed_limit_and_holds_still() {
        let mut arm = LoopbackArm::new(Isometry3::identity(), 0.2, 1.0);
        let target = Isometry3::translation(0.1, 0.0, 0.0);
        arm.step(0, &Motion::Hold);
        let m = arm.step(
            100_000_000,
            &Motion::Follow {
                target,
                gripper_close: false,
                accepted: 1,
                stamps: shared_types::CycleStamps::default(),
            },
        );
        assert!((m.ee.translation.vector - Vector3::new(0.02, 0.0, 0.0)).norm() < 1e-12);
        let held = arm.step(1_100_000_000, &Motion::Hold);
        assert_eq!(held.ee, m.ee);
    }
}
