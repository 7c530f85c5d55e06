//! Each task's success detector, on a scripted success and a scripted failure in the physics.

use pp_sim::cameras::CameraRig;
use pp_sim::episode::run_plan;
use pp_sim::scene::SceneSpec;
use pp_sim::script::{Outcome, PlanPlayer, Variation, plan};
use pp_sim::tasks::{Split, Task};
use pp_sim::world::{World, home_pose};
use shared_types::method::CONTROL_RATE_HZ;

fn play(task: Task, outcome: Outcome, seed: u64) -> pp_sim::episode::Summary {
    let spec = SceneSpec::new(task);
    let mut world = World::new(spec, CameraRig::stereo()).unwrap();
    let placement = world.reset(seed, Split::Train);
    let player = PlanPlayer::new(
        home_pose(),
        plan(
            &placement,
            spec.instance,
            outcome,
            &Variation::none(),
            &home_pose(),
        ),
    );
    let mut max_grasp = false;
    let s = run_plan(&mut world, &player, 1.0, CONTROL_RATE_HZ, |w, _| {
        max_grasp |= w.grasped()
    });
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

/// The generalisation axes are physically sound: the scripted plan still succeeds with the novel
/// instances, from held-out positions, among distractors; and held-out positions lie outside
/// the training ones.
#[test]
fn novel_instances_held_out_positions_and_distractors_are_performable() {
    use pp_sim::scene::Instance;
    use pp_sim::tasks::Placement;
    for (i, task) in Task::ALL.into_iter().enumerate() {
        let spec = SceneSpec {
            instance: Instance::Novel,
            distractors: true,
            ..SceneSpec::new(task)
        };
        let mut world = World::new(spec, CameraRig::stereo()).unwrap();
        let placement = world.reset(100 + i as u64, Split::HeldOut);
        let player = PlanPlayer::new(
            home_pose(),
            plan(
                &placement,
                spec.instance,
                Outcome::Success,
                &Variation::none(),
                &home_pose(),
            ),
        );
        let s = run_plan(&mut world, &player, 1.0, CONTROL_RATE_HZ, |_, _| {});
        assert!(
            s.success,
            "{task:?} novel, held out, distractors: {s:?} at {placement:?}"
        );
        let outside = match placement {
            Placement::Drawer { cabinet, .. } => cabinet[1].abs() > 0.10,
            Placement::Bread { bread, plate, .. } => {
                !(0.46..0.56).contains(&bread[0]) && !(0.48..0.58).contains(&plate[0])
            }
            Placement::Bottle { bottle, .. } => !(0.48..0.58).contains(&bottle[0]),
        };
        assert!(outside, "{placement:?} is a held-out position");
    }
}

/// Instances drawn from seeds, of both splits: each is a physical instance of its task's kind
/// (the scripted plan, which reads its sizes, still performs the task), and the draw is the
/// seed's alone.
#[test]
fn drawn_instances_are_performable_and_the_seeds_own() {
    use pp_sim::scene::{Instance, UNSEEN_INSTANCES_FROM};
    use pp_sim::tasks::{dims, objects_xml};
    for (i, task) in Task::ALL.into_iter().enumerate() {
        for seed in [7 + i as u64, UNSEEN_INSTANCES_FROM + 3 + i as u64] {
            let instance = Instance::Drawn(seed);
            assert_eq!(instance.unseen(), seed >= UNSEEN_INSTANCES_FROM);
            assert_eq!(objects_xml(task, instance), objects_xml(task, instance));
            assert_ne!(
                dims(instance),
                dims(Instance::Drawn(seed + 1)),
                "another seed, another instance"
            );
            let spec = SceneSpec {
                instance,
                ..SceneSpec::new(task)
            };
            let mut world = World::new(spec, CameraRig::stereo()).unwrap();
            let placement = world.reset(200 + seed, Split::Train);
            let player = PlanPlayer::new(
                home_pose(),
                plan(
                    &placement,
                    instance,
                    Outcome::Success,
                    &Variation::none(),
                    &home_pose(),
                ),
            );
            let s = run_plan(&mut world, &player, 1.0, CONTROL_RATE_HZ, |_, _| {});
            assert!(
                s.success,
                "{task:?} instance {seed} ({:?}): {s:?} at {placement:?}",
                dims(instance)
            );
        }
    }
}
