//! Episodes: the world advanced one control cycle at a time, and what is reported at the end.

use crate::scene::Instance;
use crate::script::PlanPlayer;
use crate::tasks::Task;
use crate::world::World;

/// Physics steps (1 ms) in control cycle `k` at `rate_hz` cycles a second (the deployment's
/// `control_rate_hz`, the one owner of the rate): at 6 Hz 167 or 166, so that cycles keep exact
/// time.
pub fn steps_in_cycle(k: u64, rate_hz: f64) -> u32 {
    // The ceiling of k * 1000 / rate: exact at whole rates (an integer quotient of two integers
    // is exact in floating point).
    let edge = |k: u64| (k as f64 * 1000.0 / rate_hz).ceil() as u64;
    (edge(k + 1) - edge(k)) as u32
}

/// The end-of-episode report.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub task: Task,
    pub instance: Instance,
    pub seed: u64,
    pub success: bool,
    /// The detector's figure (drawer opening m, bread-plate distance m, bottle tilt rad).
    pub measure: f64,
    pub time_s: f64,
    /// When the success it ended with began (s from the episode's start); None: it failed.
    pub time_to_success_s: Option<f64>,
    pub cycles: u64,
    /// Lockstep cycles the world advanced without a new command (the pipeline late or
    /// holding): the arm went on to its last target.
    pub stalled_cycles: u64,
    pub collisions: u32,
    /// Grasps helped by anything but contact and friction: none; the field keeps it stated.
    pub grasp_assists: u32,
}

impl Summary {
    pub fn of(world: &World, cycles: u64) -> Summary {
        let j = world.judge();
        let e = world.episode();
        Summary {
            task: world.spec().task,
            instance: world.spec().instance,
            seed: e.seed,
            success: j.success,
            measure: j.measure,
            time_s: e.time_s,
            time_to_success_s: j.success.then_some(e.time_s),
            cycles,
            stalled_cycles: 0,
            collisions: e.collisions,
            grasp_assists: 0,
        }
    }
}

/// Plays `player` on `world` at `rate_hz` control cycles a second, then lets the world settle
/// for `settle_s`; `on_cycle` sees the world after each cycle (logging, rendering).
pub fn run_plan(
    world: &mut World,
    player: &PlanPlayer,
    settle_s: f64,
    rate_hz: f64,
    mut on_cycle: impl FnMut(&mut World, u64),
) -> Summary {
    let cycles = ((player.duration_s() + settle_s) * rate_hz).ceil() as u64;
    for k in 0..cycles {
        let (pose, close) = player.at(k as f64 / rate_hz);
        world.command(pose, close);
        world.step(steps_in_cycle(k, rate_hz));
        on_cycle(world, k);
    }
    Summary::of(world, cycles)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seconds_cycles_are_exactly_one_second_at_any_whole_rate() {
        let total: u32 = (0..6).map(|k| steps_in_cycle(k, 6.0)).sum();
        assert_eq!(total, 1000);
        assert!((0..600).all(|k| matches!(steps_in_cycle(k, 6.0), 166 | 167)));
        for rate in [1u64, 5, 10, 15, 30] {
            let total: u32 = (0..rate * 7).map(|k| steps_in_cycle(k, rate as f64)).sum();
            assert_eq!(total, 7000, "{rate} Hz");
        }
    }
}
