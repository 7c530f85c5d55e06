//! Each task's success detector, on a scripted success and a scripted failure in the physics.

use pp_sim::cameras::CameraRig;
use pp_sim::episode::run_plan;
use pp_sim::scene::SceneSpec;
use pp_sim::script::{Outcome, PlanPlayer, Variation, plan};
use pp_sim::tasks::{Split, Task};
use pp_sim::world::{World, home_pose};

fn play(task: Task, outcome: Outcome, seed: u64) -> pp_sim::episode::Summary {
    let spec = SceneSpec::new(task);
    let mut world = World::new(spec, CameraRig::stereo()).unwrap();
    let placement = world.reset(seed, Split::Train);
    let player = PlanPlayer::new(home_pose(), plan(&placement, spec.instance, outcome, &Variation::none(), &home_pose()));
    let mut max_grasp = false;
    let s = run_plan(&mut world, &player, 1.0, |w, _| max_grasp |= w.grasped());
    eprintln!("{task:?} {outcome:?}: {s:?} placement {placement:?} grasped {max_grasp}");
    s
}

#[test]
fn close_drawer_detector() {
    assert!(play(Task::CloseDrawer, Outcome::Success, 1).success);
    assert!(!play(Task::CloseDrawer, Outcome::Failure, 1).success);
}

#[test]
fn bread_on_plate_detector() {
    assert!(play(Task::BreadOnPlate, Outcome::Success, 2).success);
    assert!(!play(Task::BreadOnPlate, Outcome::Failure, 2).success);
}

#[test]
fn bottle_upright_detector() {
    assert!(play(Task::BottleUpright, Outcome::Success, 3).success);
    assert!(!play(Task::BottleUpright, Outcome::Failure, 3).success);
}
