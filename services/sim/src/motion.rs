//! The hand's Cartesian motion: an online jerk-limited follower of the commanded end-effector
//! target, bounded by the FR3's published Cartesian limits.
//!
//! The FR3 (like the FER) refuses Cartesian commands whose velocity, acceleration or jerk exceed
//! (Franka Control Interface documentation, "Robot and interface specifications", Cartesian
//! limits): translation 3.0 m/s, 9.0 m/s^2, 4500 m/s^3; rotation 2.5 rad/s, 17 rad/s^2,
//! 8500 rad/s^3. A robot under Cartesian target control (the bridge's `fci` backend) moves toward
//! each new target along such a profile; the simulator's hand does the same, so that what the
//! policy sees move is what the arm could do.
//!
//! The follower is a cascade per motion (translation, rotation): the remaining distance gives a
//! desired speed (linear near the target, `sqrt(2 a d)` further out so that braking stays
//! feasible, capped at the velocity limit); the velocity error gives a desired acceleration
//! (likewise shaped by the jerk limit); the acceleration error gives the jerk, clamped. Each
//! stage only ever asks for what the next can deliver, so the limits hold on the integrated
//! trajectory without a hard clamp on velocity (which would turn into a jerk spike).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Velocity, acceleration and jerk bounds of one motion (translation in m, rotation in rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
}

/// The FR3's Cartesian limits (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianLimits {
    pub translation: Bounds,
    pub rotation: Bounds,
}

impl CartesianLimits {
    pub const FR3: CartesianLimits = CartesianLimits {
        translation: Bounds {
            velocity: 3.0,
            acceleration: 9.0,
            jerk: 4500.0,
        },
        rotation: Bounds {
            velocity: 2.5,
            acceleration: 17.0,
            jerk: 8500.0,
        },
    };

    /// Every bound scaled by `factor` (0, 1]: the follower plans under a margin so that
    /// discretisation never brings the trajectory up to the robot's own limits.
    pub fn scaled(&self, factor: f64) -> CartesianLimits {
        let s = |b: Bounds| Bounds {
            velocity: b.velocity * factor,
            acceleration: b.acceleration * factor,
            jerk: b.jerk * factor,
        };
        CartesianLimits {
            translation: s(self.translation),
            rotation: s(self.rotation),
        }
    }
}

/// Share of the FR3 limits the follower plans with.
pub const PLANNING_MARGIN: f64 = 0.8;

/// Loop gains (1/s) of the cascade: position, velocity, acceleration. Each loop is four times
/// faster than the one around it, which keeps the linear regime well damped.
const GAINS: [f64; 3] = [12.0, 48.0, 192.0];

/// One motion's state: position-like error is supplied by the caller.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Axis3 {
    velocity: Vector3<f64>,
    acceleration: Vector3<f64>,
}

impl Axis3 {
    /// Advances by `dt` toward closing `error` (target minus current), returns the displacement.
    fn step(&mut self, error: Vector3<f64>, b: &Bounds, dt: f64) -> Vector3<f64> {
        let distance = error.norm();
        let speed = (GAINS[0] * distance)
            .min((2.0 * 0.5 * b.acceleration * distance).sqrt())
            .min(b.velocity);
        let v_des = if distance > 0.0 {
            error * (speed / distance)
        } else {
            Vector3::zeros()
        };
        let dv = v_des - self.velocity;
        let dv_norm = dv.norm();
        let accel = (GAINS[1] * dv_norm)
            .min((2.0 * 0.5 * b.jerk * dv_norm).sqrt())
            .min(b.acceleration);
        let a_des = if dv_norm > 0.0 {
            dv * (accel / dv_norm)
        } else {
            Vector3::zeros()
        };
        let mut jerk = (a_des - self.acceleration) * GAINS[2];
        let j = jerk.norm();
        if j > b.jerk {
            jerk *= b.jerk / j;
        }
        self.acceleration += jerk * dt;
        let v_prev = self.velocity;
        self.velocity += self.acceleration * dt;
        // Trapezoid in velocity: the displacement the finite differences of the log will see.
        (v_prev + self.velocity) * (0.5 * dt)
    }
}

/// The follower: current pose, velocity and acceleration of the end effector.
#[derive(Debug, Clone)]
pub struct CartesianFollower {
    limits: CartesianLimits,
    pose: Isometry3<f64>,
    translation: Axis3,
    rotation: Axis3,
}

impl CartesianFollower {
    /// At rest at `pose`, planning under `limits` (see [`PLANNING_MARGIN`]).
    pub fn new(pose: Isometry3<f64>, limits: CartesianLimits) -> CartesianFollower {
        CartesianFollower {
            limits,
            pose,
            translation: Axis3::default(),
            rotation: Axis3::default(),
        }
    }

    pub fn pose(&self) -> Isometry3<f64> {
        self.pose
    }

    /// Linear velocity (m/s) and angular velocity (rad/s, base frame).
    pub fn twist(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.translation.velocity, self.rotation.velocity)
    }

    /// Stops at the current pose (episode reset, or a Stop).
    pub fn reset(&mut self, pose: Isometry3<f64>) {
        self.pose = pose;
        self.translation = Axis3::default();
        self.rotation = Axis3::default();
    }

    /// Moves one period `dt` toward `target`.
    pub fn step(&mut self, target: &Isometry3<f64>, dt: f64) -> Isometry3<f64> {
        let dp = self.translation.step(
            target.translation.vector - self.pose.translation.vector,
            &self.limits.translation,
            dt,
        );
        // Rotation error as a base-frame rotation vector: target = exp(e) * current.
        let e = (target.rotation * self.pose.rotation.inverse()).scaled_axis();
        let dr = self.rotation.step(e, &self.limits.rotation, dt);
        let rotation = UnitQuaternion::from_scaled_axis(dr) * self.pose.rotation;
        self.pose = Isometry3::from_parts(
            Translation3::from(self.pose.translation.vector + dp),
            rotation.renormalize_fast_and_return(),
        );
        self.pose
    }
}

trait Renormalize {
    fn renormalize_fast_and_return(self) -> Self;
}

impl Renormalize for UnitQuaternion<f64> {
    fn renormalize_fast_and_return(mut self) -> Self {
        self.renormalize_fast();
        self
    }
}

/// The largest velocity, acceleration and jerk a sampled trajectory shows, by finite
/// differences of its positions (translation) and of its rotations (rotation vectors of the
/// relative rotation between samples).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Observed {
    pub translation: [f64; 3],
    pub rotation: [f64; 3],
}

impl Observed {
    pub fn of(poses: &[Isometry3<f64>], dt: f64) -> Observed {
        let vel_t: Vec<Vector3<f64>> = poses
            .windows(2)
            .map(|w| (w[1].translation.vector - w[0].translation.vector) / dt)
            .collect();
        let vel_r: Vec<Vector3<f64>> = poses
            .windows(2)
            .map(|w| (w[1].rotation * w[0].rotation.inverse()).scaled_axis() / dt)
            .collect();
        Observed {
            translation: maxima(&vel_t, dt),
            rotation: maxima(&vel_r, dt),
        }
    }

    /// Whether every figure is within `limits`.
    pub fn within(&self, limits: &CartesianLimits) -> bool {
        let ok = |o: &[f64; 3], b: &Bounds| {
            o[0] <= b.velocity && o[1] <= b.acceleration && o[2] <= b.jerk
        };
        ok(&self.translation, &limits.translation) && ok(&self.rotation, &limits.rotation)
    }
}

fn maxima(velocity: &[Vector3<f64>], dt: f64) -> [f64; 3] {
    let acc: Vec<Vector3<f64>> = velocity.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
    let jerk = acc.windows(2).map(|w| ((w[1] - w[0]) / dt).norm());
    let max = |it: &mut dyn Iterator<Item = f64>| it.fold(0.0_f64, f64::max);
    [
        max(&mut velocity.iter().map(|v| v.norm())),
        max(&mut acc.iter().map(|a| a.norm())),
        max(&mut jerk.into_iter()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    fn run(target: Isometry3<f64>, seconds: f64) -> Vec<Isometry3<f64>> {
        let mut f = CartesianFollower::new(
            Isometry3::identity(),
            CartesianLimits::FR3.scaled(PLANNING_MARGIN),
        );
        let mut log = vec![f.pose()];
        for _ in 0..(seconds / DT) as usize {
            log.push(f.step(&target, DT));
        }
        log
    }

    #[test]
    fn a_20_cm_step_arrives_within_the_fr3_limits() {
        let target = Isometry3::translation(0.2, 0.0, 0.0);
        let log = run(target, 1.0);
        let o = Observed::of(&log, DT);
        assert!(o.within(&CartesianLimits::FR3), "{o:?}");
        let end = log.last().unwrap().translation.vector;
        assert!(
            (end - target.translation.vector).norm() < 1e-4,
            "ends at {end}"
        );
        // And it is not a crawl: at least half the planned velocity limit is reached.
        assert!(
            o.translation[0] > 0.5 * 2.4 * 0.5,
            "peak speed {}",
            o.translation[0]
        );
    }

    #[test]
    fn a_rotation_step_and_a_retarget_mid_motion_stay_within_limits() {
        let mut f = CartesianFollower::new(
            Isometry3::identity(),
            CartesianLimits::FR3.scaled(PLANNING_MARGIN),
        );
        let a = Isometry3::new(Vector3::new(0.1, -0.05, 0.02), Vector3::new(0.0, 0.0, 1.2));
        let b = Isometry3::new(Vector3::new(-0.05, 0.1, 0.0), Vector3::new(0.8, 0.0, -0.4));
        let mut log = vec![f.pose()];
        for i in 0..1500 {
            let t = if i < 120 { &a } else { &b };
            log.push(f.step(t, DT));
        }
        let o = Observed::of(&log, DT);
        assert!(o.within(&CartesianLimits::FR3), "{o:?}");
        let end = log.last().unwrap();
        assert!((end.translation.vector - b.translation.vector).norm() < 1e-4);
        assert!(end.rotation.angle_to(&b.rotation) < 1e-3);
    }

    #[test]
    fn the_observed_figures_catch_a_teleport() {
        let log = vec![
            Isometry3::identity(),
            Isometry3::identity(),
            Isometry3::translation(0.01, 0.0, 0.0),
        ];
        let o = Observed::of(&log, DT);
        assert!(!o.within(&CartesianLimits::FR3));
    }
}
