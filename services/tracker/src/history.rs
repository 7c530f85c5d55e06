//! Recent robot states, so that the robot points of a frame are those of the arm at the frame's
//! capture time, not of whatever state came last (the cameras and the arm tick independently:
//! at 0.3 m/s, 10 ms of skew is 3 mm).

use nalgebra::Isometry3;
use pp_geometry::{isometry_from_pose, pose_from_isometry};
use shared_types::RobotState;

/// States kept: 32 at the bridge's 100 Hz is 0.32 s, longer than any capture-to-tracker delay.
pub const CAPACITY: usize = 32;

pub struct RobotHistory {
    ring: [Option<RobotState>; CAPACITY],
    next: usize,
}

impl Default for RobotHistory {
    fn default() -> Self {
        Self::new()
    }
}

impl RobotHistory {
    pub const fn new() -> RobotHistory {
        RobotHistory {
            ring: [None; CAPACITY],
            next: 0,
        }
    }

    /// Adds a state (in arrival order, which is the bridge's time order).
    pub fn push(&mut self, s: RobotState) {
        self.ring[self.next] = Some(s);
        self.next = (self.next + 1) % CAPACITY;
    }

    pub fn newest(&self) -> Option<&RobotState> {
        self.ring[(self.next + CAPACITY - 1) % CAPACITY].as_ref()
    }

    /// The state at `t_ns`: interpolated between the two states around it (position linearly,
    /// orientation by slerp, finger width linearly; the later state's other fields); the oldest
    /// or the newest when `t_ns` lies outside, if within `max_gap_ns` of it (None past that:
    /// the arm may have moved since). Allocation-free.
    pub fn at(&self, t_ns: u64, max_gap_ns: u64) -> Option<RobotState> {
        let newest = *self.newest()?;
        if t_ns >= newest.t_ns {
            return (t_ns - newest.t_ns <= max_gap_ns).then_some(newest);
        }
        let mut later = newest;
        for k in 2..=CAPACITY {
            let Some(earlier) = self.ring[(self.next + CAPACITY - k) % CAPACITY] else {
                break;
            };
            if earlier.t_ns <= t_ns {
                let span = later.t_ns.saturating_sub(earlier.t_ns).max(1) as f64;
                let s = (t_ns - earlier.t_ns) as f64 / span;
                let (a, b) = (
                    isometry_from_pose(&earlier.ee_pose),
                    isometry_from_pose(&later.ee_pose),
                );
                let pose = Isometry3::from_parts(
                    a.translation.vector.lerp(&b.translation.vector, s).into(),
                    a.rotation.slerp(&b.rotation, s),
                );
                let mut out = later;
                out.ee_pose = pose_from_isometry(&pose);
                out.gripper_width_m =
                    earlier.gripper_width_m + s * (later.gripper_width_m - earlier.gripper_width_m);
                return Some(out);
            }
            later = earlier;
        }
        (later.t_ns - t_ns <= max_gap_ns).then_some(later)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::Pose;

    fn state(t_ns: u64, x: f64, width: f64) -> RobotState {
        let mut s: RobotState = shared_types::zeroed();
        s.t_ns = t_ns;
        s.ee_pose = Pose {
            position_m: [x, 0.0, 0.3],
            orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
        };
        s.gripper_width_m = width;
        s
    }

    #[test]
    fn a_capture_between_two_states_gets_the_pose_in_between() {
        let mut h = RobotHistory::new();
        assert!(h.at(5, u64::MAX).is_none());
        h.push(state(0, 0.40, 0.08));
        h.push(state(10_000_000, 0.41, 0.06));
        h.push(state(20_000_000, 0.43, 0.04));
        let s = h.at(15_000_000, u64::MAX).unwrap();
        assert!(
            (s.ee_pose.position_m[0] - 0.42).abs() < 1e-12,
            "{:?}",
            s.ee_pose
        );
        assert!((s.gripper_width_m - 0.05).abs() < 1e-12);
        assert_eq!(
            h.at(30_000_000, u64::MAX).unwrap().t_ns,
            20_000_000,
            "after the newest: the newest"
        );
        assert_eq!(h.at(0, u64::MAX).unwrap().ee_pose.position_m[0], 0.40);
        // States of any age were used before: a frame 300 ms after the newest (a bridge gone
        // quiet) gets none within 250 ms.
        let gap = 250_000_000;
        assert!(h.at(320_000_000, gap).is_none());
        assert_eq!(h.at(200_000_000, gap).unwrap().t_ns, 20_000_000);
    }

    #[test]
    fn the_ring_keeps_the_newest_states() {
        let mut h = RobotHistory::new();
        for k in 0..100u64 {
            h.push(state(k * 10_000_000, k as f64, 0.08));
        }
        assert_eq!(h.newest().unwrap().t_ns, 990_000_000);
        // Older than the ring: the oldest kept.
        assert_eq!(
            h.at(0, u64::MAX).unwrap().t_ns,
            (100 - CAPACITY as u64) * 10_000_000
        );
        // 680 ms before the oldest state kept: none.
        assert!(h.at(0, 250_000_000).is_none());
    }
}
