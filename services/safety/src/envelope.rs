//! The safety envelope (DESIGN 5): the workspace box, the per-cycle step and turn limits, the
//! distance from where the arm is, and the refusal of non-finite poses, as one set of
//! predicates. The controller clamps an action into the envelope with [`EnvelopeLimits::clamp`];
//! the bridge admits a command with [`EnvelopeLimits::admit`]. The clamp only ever returns what
//! the admission accepts (the property tests at the end), so the two cannot drift apart.
//!
//! Both measure a step from the same [`Reference`]: the target the bridge last accepted, which
//! the bridge reports in every `RobotState` (`target_pose`), or where the arm is when it has
//! accepted none (start, new episode, after a reset). A refused command is never a reference.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use shared_types::Pose;
use shared_types::command_flags::{
    CLAMPED_NEAR_ARM, CLAMPED_ROTATION_STEP, CLAMPED_TRANSLATION_STEP, CLAMPED_WORKSPACE,
};

/// Rounding allowed by the admission: the controller clamps to a limit exactly, and the pose
/// reaches the bridge through a quaternion. Metres, radians.
pub const CHECK_TOLERANCE: f64 = 1e-6;

/// The rounding of a point the clamp put on a limit (a thousandth of the admission's
/// tolerance).
const CLAMP_ROUNDING: f64 = 1e-9;

/// What the arm may move between the `RobotState` the controller read and the one the bridge
/// holds the command to (one state period, 10 ms at 100 Hz, at the Franka Hand's 0.5 m/s
/// Cartesian speed in this runtime's deployments). The clamp keeps this much inside every
/// limit measured from the arm, so the admission, which is exact, accepts what it returns.
pub const ARM_READ_SLACK_M: f64 = 0.005;
/// The same for rotation (FR3: 2.5 rad/s Cartesian rotation limit, 10 ms; rounded up).
pub const ARM_READ_SLACK_RAD: f64 = 0.025;

/// The limits, all in the robot's base frame. Read from the deployment's `[envelope]` section
/// ([`crate::EnvelopeConfig`]), the one place they are configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeLimits {
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// Largest translation from the reference in one command.
    pub max_translation_step_m: f64,
    /// Largest rotation from the reference in one command.
    pub max_rotation_step_rad: f64,
    /// Largest distance of a target from where the arm is measured.
    pub max_from_arm_m: f64,
    /// Largest rotation of a target from the arm's measured orientation.
    pub max_turn_from_arm_rad: f64,
}

/// Where a step is measured from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reference {
    /// The target the bridge last accepted (in this episode, since the last reset).
    Target(Isometry3<f64>),
    /// No target accepted: where the arm is.
    Arm(Isometry3<f64>),
}

impl Reference {
    pub fn pose(&self) -> &Isometry3<f64> {
        match self {
            Reference::Target(p) | Reference::Arm(p) => p,
        }
    }
}

/// Why a pose is outside the envelope.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Violation {
    /// NaN or infinite, or an orientation that is no rotation (a zero quaternion).
    NonFinite,
    Workspace,
    /// Further from the reference than a step or a turn.
    Step,
    /// Further from where the arm is than `max_from_arm_m` or `max_turn_from_arm_rad`.
    FarFromArm,
}

/// A target inside the envelope, and how it was altered on the way ([`shared_types::command_flags`]
/// `CLAMPED_*` bits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clamped {
    pub target: Isometry3<f64>,
    pub flags: u32,
}

/// Whether `pose` is a pose at all: finite, with a quaternion that normalises. Its squared
/// norm must be finite too: a component near `f64::MAX` is finite, but its square is not, and
/// the quaternion normalises to zero.
pub fn is_valid_pose(pose: &Pose) -> bool {
    let norm2: f64 = pose.orientation_xyzw.iter().map(|v| v * v).sum();
    pose.is_finite() && norm2.is_finite() && norm2 > 1e-6
}

/// The numbers one check holds a pose to: the configured limits for the admission, tightened
/// by the read slack for the clamp.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    step_m: f64,
    turn_rad: f64,
    from_arm_m: f64,
    turn_from_arm_rad: f64,
}

impl EnvelopeLimits {
    /// Admits `target` (the bridge): inside the box, within a step and a turn of `reference`,
    /// within `max_from_arm` of the arm's measured pose `arm`. Exact, up to [`CHECK_TOLERANCE`].
    pub fn admit(
        &self,
        target: &Isometry3<f64>,
        reference: &Reference,
        arm: &Isometry3<f64>,
    ) -> Result<(), Violation> {
        self.check(target, reference, arm, self.admission_bounds())
    }

    fn admission_bounds(&self) -> Bounds {
        Bounds {
            step_m: self.max_translation_step_m + CHECK_TOLERANCE,
            turn_rad: self.max_rotation_step_rad + CHECK_TOLERANCE,
            from_arm_m: self.max_from_arm_m + CHECK_TOLERANCE,
            turn_from_arm_rad: self.max_turn_from_arm_rad + CHECK_TOLERANCE,
        }
    }

    /// The clamp's bounds: from the arm (whose pose the bridge reads later than the
    /// controller), the read slack inside the limit.
    fn clamp_bounds(&self, reference: &Reference) -> Bounds {
        let from_arm = matches!(reference, Reference::Arm(_));
        Bounds {
            step_m: self.max_translation_step_m - if from_arm { ARM_READ_SLACK_M } else { 0.0 },
            turn_rad: self.max_rotation_step_rad - if from_arm { ARM_READ_SLACK_RAD } else { 0.0 },
            from_arm_m: self.max_from_arm_m - ARM_READ_SLACK_M,
            turn_from_arm_rad: self.max_turn_from_arm_rad - ARM_READ_SLACK_RAD,
        }
    }

    fn inside_box(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|i| {
            p[i] >= self.workspace_min_m[i] - CHECK_TOLERANCE
                && p[i] <= self.workspace_max_m[i] + CHECK_TOLERANCE
        })
    }

    fn check(
        &self,
        target: &Isometry3<f64>,
        reference: &Reference,
        arm: &Isometry3<f64>,
        b: Bounds,
    ) -> Result<(), Violation> {
        let finite = |p: &Isometry3<f64>| {
            p.translation.vector.iter().all(|v| v.is_finite())
                && p.rotation.coords.iter().all(|v| v.is_finite())
        };
        if !finite(target) || !finite(reference.pose()) || !finite(arm) {
            return Err(Violation::NonFinite);
        }
        let p = target.translation.vector;
        if !self.inside_box(&p) {
            return Err(Violation::Workspace);
        }
        let r = reference.pose();
        // `!(x <= limit)`: a NaN distance is outside too.
        if !((p - r.translation.vector).norm() <= b.step_m)
            || !(r.rotation.angle_to(&target.rotation) <= b.turn_rad)
        {
            return Err(Violation::Step);
        }
        if !((p - arm.translation.vector).norm() <= b.from_arm_m)
            || !(arm.rotation.angle_to(&target.rotation) <= b.turn_from_arm_rad)
        {
            return Err(Violation::FarFromArm);
        }
        Ok(())
    }

    /// Clamps `wanted` into the envelope (the controller): into the box, within a step and a
    /// turn of `reference`, near the arm. Where no pose on the way is inside (the reference
    /// itself is outside: an arm out of the box, a target the arm never followed), the
    /// violation; the caller rejects the action and the arm holds.
    pub fn clamp(
        &self,
        wanted: &Isometry3<f64>,
        reference: &Reference,
        arm: &Isometry3<f64>,
    ) -> Result<Clamped, Violation> {
        let b = self.clamp_bounds(reference);
        let r = reference.pose();
        let finite = wanted.translation.vector.iter().all(|v| v.is_finite())
            && wanted.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(Violation::NonFinite);
        }
        let mut flags = 0;
        let mut p = wanted.translation.vector;
        // The box first, then the step: the segment from a reference inside the box to a
        // point inside it stays inside (a reference outside fails the check below).
        for i in 0..3 {
            let c = p[i].clamp(self.workspace_min_m[i], self.workspace_max_m[i]);
            if c != p[i] {
                p[i] = c;
                flags |= CLAMPED_WORKSPACE;
            }
        }
        let step = p - r.translation.vector;
        if step.norm() > b.step_m {
            p = r.translation.vector + step * (b.step_m / step.norm());
            flags |= CLAMPED_TRANSLATION_STEP;
        }
        let from_arm = p - arm.translation.vector;
        if from_arm.norm() > b.from_arm_m {
            p = arm.translation.vector + from_arm * (b.from_arm_m / from_arm.norm());
            flags |= CLAMPED_NEAR_ARM;
        }
        let mut q = turn_toward(&r.rotation, &wanted.rotation, b.turn_rad);
        if q != wanted.rotation {
            flags |= CLAMPED_ROTATION_STEP;
        }
        let near = turn_toward(&arm.rotation, &q, b.turn_from_arm_rad);
        if near != q {
            q = near;
            flags |= CLAMPED_NEAR_ARM;
        }
        let target = Isometry3::from_parts(Translation3::from(p), q);
        // A point clamped onto a limit lands on it up to rounding, well inside the
        // admission's tolerance.
        let rounded = Bounds {
            step_m: b.step_m + CLAMP_ROUNDING,
            turn_rad: b.turn_rad + CLAMP_ROUNDING,
            from_arm_m: b.from_arm_m + CLAMP_ROUNDING,
            turn_from_arm_rad: b.turn_from_arm_rad + CLAMP_ROUNDING,
        };
        if self.check(&target, reference, arm, rounded).is_ok() {
            return Ok(Clamped { target, flags });
        }
        // The limits pulled against each other (the arm lags its reference): stay at the
        // reference, if that is inside.
        self.check(r, reference, arm, rounded)?;
        Ok(Clamped {
            target: *r,
            flags: flags | CLAMPED_TRANSLATION_STEP,
        })
    }
}

/// `to`, or the rotation `max_rad` from `from` on the way to it.
fn turn_toward(
    from: &UnitQuaternion<f64>,
    to: &UnitQuaternion<f64>,
    max_rad: f64,
) -> UnitQuaternion<f64> {
    let angle = from.angle_to(to);
    if angle <= max_rad {
        return *to;
    }
    from.try_slerp(to, max_rad / angle, 1e-9).unwrap_or(*from)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn limits() -> EnvelopeLimits {
        EnvelopeLimits {
            workspace_min_m: [0.2, -0.4, 0.05],
            workspace_max_m: [0.8, 0.4, 0.7],
            max_translation_step_m: 0.05,
            max_rotation_step_rad: 0.3,
            max_from_arm_m: 0.12,
            max_turn_from_arm_rad: 0.6,
        }
    }

    fn at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
        Isometry3::translation(x, y, z)
    }

    #[test]
    fn a_far_point_is_refused_and_one_step_from_it_is_refused_too() {
        // The walk-around: a far command refused, then one a step from it. The reference is
        // the last accepted target, not the refused command, so the second is refused too.
        let l = limits();
        let accepted = Reference::Target(at(0.45, 0.0, 0.35));
        let arm = at(0.45, 0.0, 0.35);
        assert_eq!(
            l.admit(&at(0.70, 0.0, 0.35), &accepted, &arm),
            Err(Violation::Step)
        );
        assert_eq!(
            l.admit(&at(0.66, 0.0, 0.35), &accepted, &arm),
            Err(Violation::Step)
        );
        assert_eq!(l.admit(&at(0.49, 0.0, 0.35), &accepted, &arm), Ok(()));
    }

    #[test]
    fn a_target_a_step_from_a_reference_the_arm_never_reached_is_far_from_the_arm() {
        let l = limits();
        // The arm stuck 15 cm behind its last target: nothing further on is admitted.
        let reference = Reference::Target(at(0.60, 0.0, 0.35));
        let arm = at(0.45, 0.0, 0.35);
        assert_eq!(
            l.admit(&at(0.62, 0.0, 0.35), &reference, &arm),
            Err(Violation::FarFromArm)
        );
        // The clamp brings it back towards the arm instead, within both limits.
        let c = l.clamp(&at(0.65, 0.0, 0.35), &reference, &arm).unwrap();
        assert!(c.flags & CLAMPED_NEAR_ARM != 0, "{c:?}");
        assert_eq!(l.admit(&c.target, &reference, &arm), Ok(()));
    }

    #[test]
    fn non_finite_and_degenerate_poses_are_no_poses() {
        let mut p = Pose::IDENTITY;
        assert!(is_valid_pose(&p));
        p.orientation_xyzw = [0.0; 4];
        assert!(!is_valid_pose(&p), "a zero quaternion normalises to NaN");
        p = Pose::IDENTITY;
        p.position_m[1] = f64::NAN;
        assert!(!is_valid_pose(&p));
        // Found by the frame fuzzer (tests/tests/fuzz_frames.rs): finite components whose
        // squares are not; the controller let the zero quaternion it normalised to through.
        p = Pose::IDENTITY;
        p.orientation_xyzw = [1.0, 0.0, 0.0, f64::MAX];
        assert!(!is_valid_pose(&p), "its norm overflows");
        let l = limits();
        let nan = at(f64::NAN, 0.0, 0.3);
        let arm = at(0.45, 0.0, 0.35);
        assert_eq!(
            l.admit(&nan, &Reference::Arm(arm), &arm),
            Err(Violation::NonFinite)
        );
        assert_eq!(
            l.clamp(&nan, &Reference::Arm(arm), &arm),
            Err(Violation::NonFinite)
        );
    }

    #[test]
    fn an_arm_outside_the_box_cannot_be_moved() {
        let l = limits();
        let arm = at(0.9, 0.0, 0.35);
        assert_eq!(
            l.clamp(&at(0.88, 0.0, 0.35), &Reference::Arm(arm), &arm),
            Err(Violation::Workspace)
        );
    }

    fn position() -> impl Strategy<Value = Vector3<f64>> {
        (-0.2..1.2f64, -0.8..0.8f64, -0.3..1.1f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    fn rotation() -> impl Strategy<Value = UnitQuaternion<f64>> {
        (-3.2..3.2f64, -3.2..3.2f64, -3.2..3.2f64)
            .prop_map(|(r, p, y)| UnitQuaternion::from_euler_angles(r, p, y))
    }

    fn pose() -> impl Strategy<Value = Isometry3<f64>> {
        (position(), rotation()).prop_map(|(p, q)| Isometry3::from_parts(Translation3::from(p), q))
    }

    /// A pose near `base`: within `reach` metres and `turn` radians of it, in any direction.
    fn near(reach: f64, turn: f64) -> impl Strategy<Value = (Vector3<f64>, Vector3<f64>)> {
        (
            (-reach..reach, -reach..reach, -reach..reach),
            (-turn..turn, -turn..turn, -turn..turn),
        )
            .prop_map(|((x, y, z), (a, b, c))| (Vector3::new(x, y, z), Vector3::new(a, b, c)))
    }

    fn moved(base: &Isometry3<f64>, (dp, dr): (Vector3<f64>, Vector3<f64>)) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(base.translation.vector + dp),
            UnitQuaternion::from_scaled_axis(dr) * base.rotation,
        )
    }

    fn limits_strategy() -> impl Strategy<Value = EnvelopeLimits> {
        (0.02..0.1f64, 0.1..0.5f64, 1.5..4.0f64, 1.5..4.0f64).prop_map(|(s, t, k, kt)| {
            EnvelopeLimits {
                max_translation_step_m: s,
                max_rotation_step_rad: t,
                max_from_arm_m: s * k,
                max_turn_from_arm_rad: t * kt,
                ..limits()
            }
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4000))]

        /// Whatever the clamp returns, the admission accepts, from either kind of reference.
        #[test]
        fn whatever_the_clamp_returns_the_admission_accepts(
            l in limits_strategy(),
            wanted in pose(),
            reference in pose(),
            lag in near(0.15, 0.6),
            from_target in any::<bool>(),
        ) {
            let arm = moved(&reference, lag);
            let reference = if from_target { Reference::Target(reference) } else { Reference::Arm(arm) };
            if let Ok(c) = l.clamp(&wanted, &reference, &arm) {
                prop_assert_eq!(l.admit(&c.target, &reference, &arm), Ok(()), "{:?}", c);
            }
        }

        /// Whatever the admission accepts is inside every limit, exactly.
        #[test]
        fn whatever_the_admission_accepts_is_inside_every_limit(
            l in limits_strategy(),
            target in pose(),
            reference in pose(),
            lag in near(0.15, 0.6),
        ) {
            let arm = moved(&reference, lag);
            let reference = Reference::Target(reference);
            if l.admit(&target, &reference, &arm).is_ok() {
                let p = target.translation.vector;
                let r = reference.pose();
                for i in 0..3 {
                    prop_assert!(p[i] >= l.workspace_min_m[i] - CHECK_TOLERANCE);
                    prop_assert!(p[i] <= l.workspace_max_m[i] + CHECK_TOLERANCE);
                }
                prop_assert!((p - r.translation.vector).norm() <= l.max_translation_step_m + CHECK_TOLERANCE);
                prop_assert!(r.rotation.angle_to(&target.rotation) <= l.max_rotation_step_rad + CHECK_TOLERANCE);
                prop_assert!((p - arm.translation.vector).norm() <= l.max_from_arm_m + CHECK_TOLERANCE);
                prop_assert!(arm.rotation.angle_to(&target.rotation) <= l.max_turn_from_arm_rad + CHECK_TOLERANCE);
            }
        }

        /// A small move from an arm at rest at its target is not altered: the envelope does
        /// not get in the way of a policy that keeps to it.
        #[test]
        fn a_move_within_the_limits_passes_unchanged(
            l in limits_strategy(),
            step in near(0.011, 0.05),
        ) {
            let home = Isometry3::from_parts(
                Translation3::new(0.45, 0.0, 0.35),
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            );
            let wanted = moved(&home, step);
            let c = l.clamp(&wanted, &Reference::Target(home), &home).unwrap();
            prop_assert_eq!(c.flags, 0);
            prop_assert_eq!(c.target, wanted);
        }
    }
}
