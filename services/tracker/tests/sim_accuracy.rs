//! Object points on simulator episodes with ground truth: the tracker's triangulated points
//! against the simulator's object-point sites, per task, with the robot's hand state as the
//! service has it; correspondence initialisation from a training reference onto held-out
//! positions, the novel instances and drawn instances never trained on.
//!
//! The accuracy goal is met on the episodes of seeds 7, 3 and 11 of every task, and
//! initialisation on held-out positions, where the bottle is also tracked through episodes;
//! on the novel instances and on unseen drawn instances of every task, initialisation with the
//! learned correspondence model (`models/correspondence`) from the training instance's
//! annotation.

use nalgebra::Vector3;
use opencv::core::Mat;
use pp_geometry::camera::Camera;
use pp_sim::cameras::CameraRig;
use pp_sim::scene::{Instance, SceneSpec};
use pp_sim::script::{Outcome, PlanPlayer, Variation, plan};
use pp_sim::tasks::{Split, Task};
use pp_sim::world::{World, home_pose};
use pp_tracker::body::BodyParams;
use pp_tracker::correspond::{CorrespondenceParams, FeatureCorrespondence};
use pp_tracker::lk::{LkParams, LkTracker};
use pp_tracker::objects::{ObjectTracker, REST_FRAMES, Thresholds};
use pp_tracker::occluder::Hand;
use pp_tracker::onnx_features::{OnnxCorrespondence, OnnxFeatureParams};
use pp_tracker::tracking::{Correspondence, rgb_to_gray};
use shared_types::TrackingStatus;

const W: usize = 640;
const H: usize = 480;

/// The reference a user would annotate: the scene at reset of `seed` (training instance),
/// its object points projected in each view.
fn reference(task: Task, seed: u64) -> Vec<(Mat, Vec<[f32; 2]>)> {
    let rig = CameraRig::stereo();
    let cams = rig.calibration().cameras;
    let mut world = World::new(SceneSpec::new(task), rig).unwrap();
    world.reset(seed, Split::Train);
    let mut rgb = vec![0u8; W * H * 3];
    (0..2)
        .map(|view| {
            world.render(view, &mut rgb).unwrap();
            let mut gray = Mat::default();
            rgb_to_gray(&rgb, W, H, &mut gray).unwrap();
            let pts = world
                .object_points()
                .iter()
                .map(|p| {
                    let px = cams[view].project(&Vector3::from(*p)).unwrap();
                    [px.x as f32, px.y as f32]
                })
                .collect();
            (gray, pts)
        })
        .collect()
}

fn tracker(task: Task, cams: &[Camera], reference: &[(Mat, Vec<[f32; 2]>)]) -> ObjectTracker {
    let c = FeatureCorrespondence::new(CorrespondenceParams::default(), reference).unwrap();
    tracker_with(task, cams, reference, Box::new(c))
}

/// The shipped correspondence model (`models/correspondence`, `correspondence/`).
fn learned(reference: &[(Mat, Vec<[f32; 2]>)]) -> Box<dyn Correspondence> {
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models/correspondence/correspondence.onnx");
    let params = OnnxFeatureParams {
        model,
        min_similarity: 0.6,
        ratio: 0.8,
        threads: 1,
    };
    Box::new(OnnxCorrespondence::new(&params, reference).unwrap())
}

fn tracker_with(
    task: Task,
    cams: &[Camera],
    reference: &[(Mat, Vec<[f32; 2]>)],
    c: Box<dyn Correspondence>,
) -> ObjectTracker {
    let n = task.object_points().len();
    ObjectTracker::new(
        [cams[0].clone(), cams[1].clone()],
        n,
        Thresholds {
            max_reprojection_px: 2.5,
            min_visible: n.div_ceil(2),
            rigid_tolerance_m: 0.006,
            reacquire_every: 5,
        },
        c,
        [
            Box::new(LkTracker::new(LkParams::default()).unwrap()),
            Box::new(LkTracker::new(LkParams::default()).unwrap()),
        ],
        [&reference[0].1, &reference[1].1],
        &task.rigid_groups(),
    )
    .with_corners(LkParams::default(), BodyParams::default())
    .unwrap()
}

/// The robot's hand as the arm's state tells the tracker.
fn hand(world: &World) -> Hand {
    Hand::franka(world.ee_pose(), world.gripper_width(), world.grasped())
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// What a tracked episode gave: the 3D errors (m) of the points reported seen, and of those
/// reported known (seen, or predicted: carried by the hand, resting), per point-frame, and the
/// largest error of a known point once the hand has let go of what it carried; how many
/// point-frames there were, and how many frames were Lost.
struct Episode {
    seen: Vec<f64>,
    known: Vec<f64>,
    after_release: f64,
    point_frames: usize,
    lost_frames: usize,
    frames: usize,
}

/// The world of `task` at placement `seed` of `split` and the arm's scripted, successful plan.
fn scripted(task: Task, seed: u64, split: Split, rig: CameraRig) -> (World, PlanPlayer) {
    let spec = SceneSpec::new(task);
    let mut world = World::new(spec, rig).unwrap();
    let placement = world.reset(seed, split);
    let plan = plan(
        &placement,
        spec.instance,
        Outcome::Success,
        &Variation::none(),
        &home_pose(),
    );
    (world, PlanPlayer::new(home_pose(), plan))
}

/// Runs the scripted episode of `task` at `fps`, tracking with the arm's hand state.
fn run_episode(task: Task, seed: u64, split: Split, fps: f64) -> Episode {
    let rig = CameraRig::stereo();
    let cams = rig.calibration().cameras;
    let reference = reference(task, 1000);
    let mut t = tracker(task, &cams, &reference);
    let (mut world, player) = scripted(task, seed, split, rig);
    let (mut a, mut b) = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
    let steps = (1000.0 / fps) as u32;
    let frames = (player.duration_s() * fps) as usize;
    let n = task.object_points().len();
    let mut e = Episode {
        seen: Vec::new(),
        known: Vec::new(),
        after_release: 0.0,
        point_frames: frames * n,
        lost_frames: 0,
        frames,
    };
    let (mut carried, mut released) = (false, false);
    for k in 0..frames {
        world.render(0, &mut a).unwrap();
        world.render(1, &mut b).unwrap();
        let r = *t.process([&a, &b], Some(&hand(&world))).unwrap();
        released |= carried && !world.grasped();
        carried = world.grasped();
        if k == 0 {
            assert!(
                t.is_started(),
                "{task:?}: correspondence places the points on the first frame"
            );
        }
        if r.status == TrackingStatus::Lost {
            e.lost_frames += 1;
        }
        let truth = world.object_points();
        for i in 0..n {
            let err = (Vector3::from(r.points_m[i]) - Vector3::from(truth[i])).norm();
            if r.visible_mask & (1 << i) != 0 {
                e.seen.push(err);
            }
            if (r.visible_mask | r.predicted_mask) & (1 << i) != 0 {
                e.known.push(err);
                if released {
                    e.after_release = e.after_release.max(err);
                }
            }
        }
        let (pose, close) = player.at(k as f64 / fps);
        world.command(pose, close);
        world.step(steps);
    }
    e
}

/// The goal: over the episode, every point the tracker reports (seen or predicted) is
/// within 5 mm at the median and 15 mm at the 95th percentile of the truth; and it reports
/// nearly all of them (at least 90 % of point-frames known, under 10 % of frames Lost), so the
/// figures cannot be met by reporting little.
fn check_accuracy(task: Task, seed: u64) {
    let failures = accuracy(task, seed);
    assert!(failures.is_empty(), "{}", failures.join("; "));
}

/// The goal's checks on one episode: what fails, empty when it is met.
fn accuracy(task: Task, seed: u64) -> Vec<String> {
    let mut e = run_episode(task, seed, Split::Train, 15.0);
    let known_share = e.known.len() as f64 / e.point_frames as f64;
    let seen_share = e.seen.len() as f64 / e.point_frames as f64;
    let (median, p95) = (
        percentile(&mut e.known, 0.5),
        percentile(&mut e.known, 0.95),
    );
    let (seen_median, seen_p95) = (percentile(&mut e.seen, 0.5), percentile(&mut e.seen, 0.95));
    eprintln!(
        "{task:?} seed {seed}: {} frames, {} Lost; known {:.0} % of point-frames: median {:.2} mm, p95 {:.2} mm, max {:.2} mm (after release {:.2}); seen {:.0} %: median {:.2} mm, p95 {:.2} mm",
        e.frames,
        e.lost_frames,
        100.0 * known_share,
        median * 1e3,
        p95 * 1e3,
        e.known.last().unwrap() * 1e3,
        e.after_release * 1e3,
        100.0 * seen_share,
        seen_median * 1e3,
        seen_p95 * 1e3,
    );
    let mut failures = Vec::new();
    let what = format!("{task:?} seed {seed}");
    if known_share < 0.9 {
        failures.push(format!(
            "{what}: only {:.0} % of point-frames known",
            100.0 * known_share
        ));
    }
    if e.lost_frames as f64 >= 0.1 * e.frames as f64 {
        failures.push(format!(
            "{what}: {} of {} frames Lost",
            e.lost_frames, e.frames
        ));
    }
    if median > 0.005 {
        failures.push(format!("{what}: median 3D error {:.2} mm", median * 1e3));
    }
    if p95 > 0.015 {
        failures.push(format!("{what}: p95 3D error {:.2} mm", p95 * 1e3));
    }
    // What the hand let go of lands where the tracker expects it (the bread dropped onto the
    // plate from a centimetre above it): the tracker is not left a centimetre high.
    if e.after_release > 0.010 {
        failures.push(format!(
            "{what}: {:.2} mm off after the hand let go",
            e.after_release * 1e3
        ));
    }
    failures
}

#[test]
fn close_drawer_points_within_5_mm_median_15_mm_p95() {
    check_accuracy(Task::CloseDrawer, 7);
}

#[test]
fn bread_on_plate_points_within_5_mm_median_15_mm_p95() {
    check_accuracy(Task::BreadOnPlate, 7);
}

#[test]
fn bottle_upright_points_within_5_mm_median_15_mm_p95() {
    check_accuracy(Task::BottleUpright, 7);
}

/// The same on two more episodes of each task (all run, then the failures are listed).
#[test]
fn every_task_within_5_mm_median_15_mm_p95_on_seeds_3_and_11() {
    let mut failures = Vec::new();
    for seed in [3, 11] {
        for task in Task::ALL {
            failures.extend(accuracy(task, seed));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("; "));
}

/// Held-out positions at the control rate (6 Hz, as the closed loop sees them): the bottle is
/// tracked through each episode, never lost for a tenth of it, its points within 10 mm at the
/// median (the 5 mm goal is the training positions'). Seed 3101 lies turned so that
/// correspondence misplaces one of its points in one view by 55 px and misses four in the
/// other; the first frame's pose from one view must not follow the stray point.
#[test]
fn the_bottle_is_tracked_from_held_out_positions() {
    let mut failures = Vec::new();
    for seed in 3100..3105 {
        let mut e = run_episode(Task::BottleUpright, seed, Split::HeldOut, 6.0);
        let known = e.known.len() as f64 / e.point_frames as f64;
        let median = percentile(&mut e.known, 0.5);
        let what = format!(
            "seed {seed}: {} of {} frames Lost, {:.0} % of point-frames known, median {:.1} mm",
            e.lost_frames,
            e.frames,
            100.0 * known,
            median * 1e3
        );
        eprintln!("{what}");
        if e.lost_frames as f64 >= 0.1 * e.frames as f64 || known < 0.9 || !(median <= 0.010) {
            failures.push(what);
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("; "));
}

/// Initialisation from the training reference: every point of the first frame placed (in its
/// own pixels, or by its body's pose where correspondence missed it in one view) within
/// `tol_px` of its true pixel in both views.
fn check_initialisation(task: Task, instance: Instance, split: Split, tol_px: f64) {
    check_initialisation_with(task, instance, split, 21, tol_px, false).unwrap();
}

/// The same with SIFT or the learned model, at `seed`'s placement: the worst error, or why
/// it failed.
fn check_initialisation_with(
    task: Task,
    instance: Instance,
    split: Split,
    seed: u64,
    tol_px: f64,
    learned_model: bool,
) -> Result<f64, String> {
    let rig = CameraRig::stereo();
    let cams = rig.calibration().cameras;
    let reference = reference(task, 1000);
    let c: Box<dyn Correspondence> = if learned_model {
        learned(&reference)
    } else {
        Box::new(FeatureCorrespondence::new(CorrespondenceParams::default(), &reference).unwrap())
    };
    let mut t = tracker_with(task, &cams, &reference, c);
    let spec = SceneSpec {
        instance,
        ..SceneSpec::new(task)
    };
    let mut world = World::new(spec, rig.clone()).unwrap();
    world.reset(seed, split);
    let (mut a, mut b) = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
    world.render(0, &mut a).unwrap();
    world.render(1, &mut b).unwrap();
    let r = *t.process([&a, &b], Some(&hand(&world))).unwrap();
    let backend = if learned_model { "learned" } else { "SIFT" };
    let what = format!("{backend} {task:?} {instance:?} {split:?} seed {seed}");
    if !t.is_started() {
        return Err(format!("{what}: not initialised"));
    }
    let truth = world.object_points();
    let mut worst = 0.0f64;
    for (view, cam) in cams.iter().enumerate() {
        for (i, p) in truth.iter().enumerate() {
            if r.visible_mask & (1 << i) == 0 {
                return Err(format!("{what}: point {i} not placed"));
            }
            let px = cam.project(&Vector3::from(*p)).unwrap();
            let got = r.pixels[view][i];
            worst = worst.max((f64::from(got.x) - px.x).hypot(f64::from(got.y) - px.y));
        }
    }
    eprintln!(
        "{what}: worst transfer {worst:.2} px, status {:?}",
        r.status
    );
    if worst <= tol_px {
        Ok(worst)
    } else {
        Err(format!(
            "{what}: a point lands {worst:.2} px from its place"
        ))
    }
}

/// Held-out positions of the training instances, within 4 px.
#[test]
fn correspondence_initialises_on_held_out_positions() {
    for task in Task::ALL {
        check_initialisation(task, Instance::Train, Split::HeldOut, 4.0);
    }
}

/// The novel instances (another size, shape, colour and pattern), within 8 px, with the
/// learned correspondence model and the training instance's annotation only (SIFT does not
/// match another colour and pattern).
#[test]
fn correspondence_initialises_on_novel_instances() {
    let mut failures = Vec::new();
    for task in Task::ALL {
        for split in [Split::Train, Split::HeldOut] {
            if let Err(e) = check_initialisation_with(task, Instance::Novel, split, 21, 8.0, true) {
                failures.push(e);
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("; "));
}

/// Ten drawn instances per task that the correspondence model never saw: the learned model
/// initialises every one within 8 px from the training instance's annotation; SIFT's figures
/// in the same run are printed beside (it initialises none).
#[test]
fn learned_correspondence_initialises_every_task_on_unseen_drawn_instances() {
    let (mut failures, mut sift_ok) = (Vec::new(), 0);
    for task in Task::ALL {
        for k in 0..10 {
            let instance = Instance::Drawn(pp_sim::scene::UNSEEN_INSTANCES_FROM + 700 + k);
            let seed = 40 + k;
            if let Err(e) = check_initialisation_with(task, instance, Split::Train, seed, 8.0, true)
            {
                failures.push(e);
            }
            match check_initialisation_with(task, instance, Split::Train, seed, 8.0, false) {
                Ok(_) => sift_ok += 1,
                Err(e) => eprintln!("{e}"),
            }
        }
    }
    eprintln!("SIFT initialised within 8 px on {sift_ok} of 30 unseen instances");
    assert!(failures.is_empty(), "{}", failures.join("; "));
}

/// The bread-on-plate tracker whose reference is seed 1000's scene, that scene's world and its
/// two views.
fn on_reference_scene() -> (Task, ObjectTracker, World, Vec<u8>, Vec<u8>) {
    let task = Task::BreadOnPlate;
    let rig = CameraRig::stereo();
    let cams = rig.calibration().cameras;
    let reference = reference(task, 1000);
    let t = tracker(task, &cams, &reference);
    let mut world = World::new(SceneSpec::new(task), rig).unwrap();
    world.reset(1000, Split::Train);
    let (mut a, mut b) = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
    world.render(0, &mut a).unwrap();
    world.render(1, &mut b).unwrap();
    (task, t, world, a, b)
}

#[test]
fn a_lost_object_is_reported_lost() {
    let (_, mut t, world, a, b) = on_reference_scene();
    let first = *t.process([&a, &b], Some(&hand(&world))).unwrap();
    assert_eq!(
        first.status,
        TrackingStatus::Ok,
        "every point seen on the reference scene"
    );
    // Nothing to see: the bodies are taken to rest where they were for a while (Degraded,
    // nothing claimed seen), then they are lost.
    let blank = vec![90u8; W * H * 3];
    for k in 0..REST_FRAMES {
        let r = *t.process([&blank, &blank], None).unwrap();
        assert_eq!(r.visible_mask, 0, "frame {k}: no point claims to be seen");
        assert_eq!(r.status, TrackingStatus::Degraded, "frame {k}: resting");
    }
    let last = *t.process([&blank, &blank], None).unwrap();
    assert_eq!(last.status, TrackingStatus::Lost);
    assert_eq!(
        last.visible_mask | last.predicted_mask,
        0,
        "no point claims to be known"
    );
}

#[test]
fn a_lost_object_is_found_again_when_it_comes_back_into_view() {
    let (task, mut t, mut world, mut a, mut b) = on_reference_scene();
    assert_eq!(
        t.process([&a, &b], None).unwrap().status,
        TrackingStatus::Ok
    );
    // The cameras see nothing until the bodies are lost.
    let blank = vec![90u8; W * H * 3];
    for _ in 0..=REST_FRAMES {
        t.process([&blank, &blank], None).unwrap();
    }
    assert_eq!(
        t.process([&blank, &blank], None).unwrap().status,
        TrackingStatus::Lost
    );
    // The scene again, the bodies elsewhere on the table: a search starts within
    // `reacquire_every` (5) frames, on a worker thread, and its placements are applied 5 frames
    // after it started. The plate is found by it (the bread, on its new place, is not here).
    world.reset(1001, Split::Train);
    world.render(0, &mut a).unwrap();
    world.render(1, &mut b).unwrap();
    let plate = task.rigid_groups()[1]
        .iter()
        .fold(0u32, |m, &i| m | (1 << i));
    let mut found = None;
    for k in 0..12 {
        let r = *t.process([&a, &b], None).unwrap();
        if r.visible_mask & plate == plate {
            found = Some(k);
            break;
        }
    }
    let k = found.expect("the plate is seen again within 12 frames");
    assert!(t.reacquisitions >= 1, "found by a search");
    assert!(
        k >= 5,
        "placed on the frame its search was due, not before (frame {k})"
    );
}

/// The frames of a scripted episode at 15 Hz (both views, the hand as the arm's state says it).
fn episode_frames(task: Task, seed: u64, frames: usize) -> Vec<(Vec<u8>, Vec<u8>, Hand)> {
    let (mut world, player) = scripted(task, seed, Split::Train, CameraRig::stereo());
    (0..frames)
        .map(|k| {
            let (mut a, mut b) = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
            world.render(0, &mut a).unwrap();
            world.render(1, &mut b).unwrap();
            let h = hand(&world);
            let (pose, close) = player.at(k as f64 / 15.0);
            world.command(pose, close);
            world.step(66);
            (a, b, h)
        })
        .collect()
}

#[test]
fn a_restarted_tracker_follows_the_next_episode_as_a_fresh_one_does() {
    let task = Task::BreadOnPlate;
    let rig = CameraRig::stereo();
    let cams = rig.calibration().cameras;
    let reference = reference(task, 1000);
    let first = episode_frames(task, 7, 60);
    let next = episode_frames(task, 3, 60);
    let mut used = tracker(task, &cams, &reference);
    for (a, b, h) in &first {
        used.process([a, b], Some(h)).unwrap();
    }
    used.restart();
    assert!(!used.is_started(), "a restart places the points again");
    let mut fresh = tracker(task, &cams, &reference);
    for (k, (a, b, h)) in next.iter().enumerate() {
        let r = *used.process([a, b], Some(h)).unwrap();
        let f = *fresh.process([a, b], Some(h)).unwrap();
        assert_eq!(r.status, f.status, "frame {k}");
        assert_eq!(r.visible_mask, f.visible_mask, "frame {k}");
        assert_eq!(
            r.points_m, f.points_m,
            "frame {k}: the same points, to the bit"
        );
    }
}
