//! The bridge's safety logic (`pp_franka_bridge::bridge::Bridge`) driving the loopback arm, on
//! a simulated clock: the bridge state tick at 1 kHz, the watchdog's verdicts at 50 Hz, the
//! controller's commands at the 6 Hz control rate. A target is held until the verdict is Run,
//! followed under Run, and a Stop ends motion for good: later Run verdicts do not move the arm
//! until the operator resets the latch.
//!
//!   cargo run -p pp_examples --example bridge_loopback

use nalgebra::{Isometry3, Translation3};
use pp_franka_bridge::bridge::{Bridge, BridgeLimits};
use pp_franka_bridge::loopback::LoopbackArm;
use pp_franka_bridge::{Motion, RobotBackend};
use pp_geometry::pose::pose_from_isometry;
use pp_safety::EnvelopeLimits;
use shared_types::{CycleStamps, SafetyState, TargetCommand};

const MS: u64 = 1_000_000;
/// The control period at 6 Hz.
const CYCLE_NS: u64 = 1_000_000_000 / 6;

/// The loop of the bridge's `main.rs`, on a clock of its own.
struct Cell {
    bridge: Bridge,
    arm: LoopbackArm,
    now_ns: u64,
    seq: u64,
    verdict_seq: u64,
}

impl Cell {
    /// One control cycle: the watchdog's verdict, the controller's command to `target`, then
    /// the bridge's state ticks until the next cycle. Returns the arm's motion at the end.
    fn cycle(&mut self, verdict: SafetyState, target: &Isometry3<f64>) -> Motion {
        let now = self.now_ns;
        self.verdict_seq += 1;
        self.bridge
            .on_verdict(verdict, self.verdict_seq, now, 1, false, now);
        self.seq += 1;
        let command = TargetCommand {
            seq: self.seq,
            epoch: 1,
            cycle_id: self.seq,
            stamps: CycleStamps {
                t_command_ns: now,
                t_capture_ns: [now - 50 * MS; 2],
                ..CycleStamps::default()
            },
            pose: pose_from_isometry(target),
            gripper_close: 0,
            flags: 0,
            // The example drives the bridge's logic, not its transport: no MAC to check.
            mac: [0; 16],
        };
        let _ = self.bridge.on_command(&command, now); // refused while not Run: the arm holds
        let mut motion = Motion::Hold;
        for ms in 1..=CYCLE_NS / MS {
            self.now_ns += MS;
            if ms % 20 == 0 {
                // A Run lets targets through for a few verdict periods only.
                self.verdict_seq += 1;
                self.bridge.on_verdict(
                    verdict,
                    self.verdict_seq,
                    self.now_ns,
                    1,
                    false,
                    self.now_ns,
                );
            }
            motion = self.bridge.motion(self.now_ns);
            let measured = self.arm.step(self.now_ns, &motion);
            self.bridge.on_measured(measured.ee);
        }
        motion
    }

    fn x(&mut self) -> f64 {
        self.arm.step(self.now_ns, &Motion::Hold).ee.translation.x
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let home = Isometry3::from_parts(
        Translation3::new(0.45, 0.0, 0.30),
        pp_geometry::backtrack::reference_reset_orientation(),
    );
    let limits = BridgeLimits {
        deadman_ns: 300 * MS,
        max_command_age_ns: 50 * MS,
        cycle_deadline_ns: CYCLE_NS,
        max_verdict_age_ns: 100 * MS,
        run_valid_ns: 100 * MS,
        envelope: EnvelopeLimits {
            workspace_min_m: [0.2, -0.4, 0.05],
            workspace_max_m: [0.8, 0.4, 0.6],
            max_translation_step_m: 0.05,
            max_rotation_step_rad: 0.2,
            max_from_arm_m: 0.15,
            max_turn_from_arm_rad: 0.6,
        },
    };
    let mut cell = Cell {
        bridge: Bridge::new(limits),
        arm: LoopbackArm::new(home, 0.25, 1.0),
        now_ns: 1_000 * MS,
        seq: 0,
        verdict_seq: 0,
    };
    cell.bridge.on_measured(home);
    // 4 cm along x, one step of the envelope away.
    let ahead = Translation3::new(0.04, 0.0, 0.0) * home;

    // 1. The watchdog says Hold (it waits for every service to be healthy): nothing moves.
    for _ in 0..3 {
        cell.cycle(SafetyState::Hold, &ahead);
    }
    let held_x = cell.x();
    println!("under Hold: x = {held_x:.3} m");

    // 2. Run: the bridge takes the commands and the arm follows them.
    for _ in 0..6 {
        cell.cycle(SafetyState::Run, &ahead);
    }
    let run_x = cell.x();
    println!("under Run:  x = {run_x:.3} m");

    // 3. Stop: motion ends, and Run verdicts after it change nothing.
    let back = home;
    cell.cycle(SafetyState::Stop, &back);
    let mut motion = Motion::Hold;
    for _ in 0..6 {
        motion = cell.cycle(SafetyState::Run, &back);
    }
    let stopped_x = cell.x();
    println!(
        "after Stop: x = {stopped_x:.3} m, stopped = {}, motion = {:?}",
        cell.bridge.stopped(),
        std::mem::discriminant(&motion) == std::mem::discriminant(&Motion::Stop)
    );

    if (held_x - 0.45).abs() > 1e-9 {
        return Err("the arm moved under Hold".into());
    }
    if (run_x - 0.49).abs() > 1e-3 {
        return Err(format!("the arm did not reach its target under Run (x = {run_x:.4})").into());
    }
    if !cell.bridge.stopped() || (stopped_x - run_x).abs() > 1e-9 {
        return Err("a Run verdict after a Stop moved the arm".into());
    }
    Ok(())
}
