//! The tracker benchmark: object-tracking time per stereo frame on simulator frames (the *bread on
//! plate* task, 10 object points, the scripted episode at 15 Hz), LK path after initialisation:
//! grey conversion, LK with forward-backward and appearance checks in both views for the points
//! and for up to 48 surface corners per body and view, occlusion by the robot's hand,
//! triangulation, each body's pose fitted to all of it (re-acquisition, the costly
//! correspondence step, is off here). The peer in the same run: OpenCV's bare pyramidal LK on
//! the same frames and points (no checks, no triangulation), which bounds what any LK tracker
//! costs. Then the frames while a lost body is searched for on the worker thread, against the
//! search itself.
//!
//!   cargo bench -p pp_tracker --bench tracker [-- --frames 120]

use std::time::{Duration, Instant};

use nalgebra::Vector3;
use opencv::core::{Mat, Point2f, Size, TermCriteria, TermCriteria_Type, Vector};
use opencv::video;
use pp_sim::cameras::CameraRig;
use pp_sim::scene::SceneSpec;
use pp_sim::script::{Outcome, PlanPlayer, Variation, plan};
use pp_sim::tasks::{Split, Task};
use pp_sim::world::{World, home_pose};
use pp_tracker::body::BodyParams;
use pp_tracker::correspond::{CorrespondenceParams, FeatureCorrespondence};
use pp_tracker::lk::{LkParams, LkTracker};
use pp_tracker::objects::{ObjectTracker, REST_FRAMES, Thresholds};
use pp_tracker::occluder::Hand;
use pp_tracker::tracking::{Correspondence, Support, rgb_to_gray};

const W: usize = 640;
const H: usize = 480;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (
        v[v.len() / 2],
        v[((v.len() - 1) as f64 * 0.99).round() as usize],
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(120);
    let task = Task::BreadOnPlate;
    let rig = CameraRig::stereo();
    let cams = rig.calibration().cameras;
    let spec = SceneSpec::new(task);
    let mut world = World::new(spec, rig)?;
    let placement = world.reset(7, Split::Train);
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
    // Render the episode first: the timing loop then measures tracking only. The reference is
    // the first frame with its true object points (what an annotation of it would hold).
    let mut views: Vec<[Vec<u8>; 2]> = Vec::with_capacity(frames);
    let mut hands = Vec::with_capacity(frames);
    let first_points = world.object_points();
    for k in 0..frames {
        let (mut a, mut b) = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
        world.render(0, &mut a)?;
        world.render(1, &mut b)?;
        views.push([a, b]);
        hands.push(Hand::franka(
            world.ee_pose(),
            world.gripper_width(),
            world.grasped(),
        ));
        let (pose, close) = player.at(k as f64 / 15.0);
        world.command(pose, close);
        world.step(66);
    }
    let mut reference: Vec<(Mat, Vec<[f32; 2]>)> = Vec::new();
    for (v, cam) in cams.iter().enumerate() {
        let mut g = Mat::default();
        rgb_to_gray(&views[0][v], W, H, &mut g)?;
        let pts = first_points
            .iter()
            .map(|p| {
                cam.project(&Vector3::from(*p))
                    .map(|px| [px.x as f32, px.y as f32])
                    .ok_or("a point behind a camera")
            })
            .collect::<Result<Vec<_>, _>>()?;
        reference.push((g, pts));
    }
    let n = task.object_points().len();
    let make = |reacquire_every| -> Result<ObjectTracker, Box<dyn std::error::Error>> {
        let correspondence =
            FeatureCorrespondence::new(CorrespondenceParams::default(), &reference)?;
        Ok(ObjectTracker::new(
            [cams[0].clone(), cams[1].clone()],
            n,
            Thresholds {
                max_reprojection_px: 2.5,
                min_visible: n.div_ceil(2),
                rigid_tolerance_m: 0.006,
                reacquire_every,
            },
            Box::new(correspondence),
            [
                Box::new(LkTracker::new(LkParams::default())?),
                Box::new(LkTracker::new(LkParams::default())?),
            ],
            [&reference[0].1, &reference[1].1],
            &task.rigid_groups(),
        )
        .with_corners(LkParams::default(), BodyParams::default())?)
    };
    let mut tracker = make(u32::MAX)?;
    tracker.process([&views[0][0], &views[0][1]], Some(&hands[0]))?;
    let mut ours = Vec::with_capacity(frames);
    // As the service runs it (`[tracker] opencv_threads = 1`).
    opencv::core::set_num_threads(1)?;
    for (f, hand) in views[1..].iter().zip(&hands[1..]) {
        let t = Instant::now();
        tracker.process([&f[0], &f[1]], Some(hand))?;
        ours.push(t.elapsed().as_secs_f64() * 1e3);
    }

    // Peer: bare LK (grey conversion, pyramids and flow in both views, same window and levels).
    let lk = LkParams::default();
    let win = Size::new(lk.window_px, lk.window_px);
    let criteria = TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        30,
        0.01,
    )?;
    let mut prev = [Mat::default(), Mat::default()];
    let mut points: [Vector<Point2f>; 2] = [0, 1].map(|v| {
        reference[v]
            .1
            .iter()
            .map(|p| Point2f::new(p[0], p[1]))
            .collect()
    });
    for v in 0..2 {
        rgb_to_gray(&views[0][v], W, H, &mut prev[v])?;
    }
    let (mut gray, mut next, mut status, mut err) = (
        Mat::default(),
        Vector::<Point2f>::new(),
        Vector::<u8>::new(),
        Vector::<f32>::new(),
    );
    let mut peer = Vec::with_capacity(frames);
    for f in &views[1..] {
        let t = Instant::now();
        for v in 0..2 {
            rgb_to_gray(&f[v], W, H, &mut gray)?;
            video::calc_optical_flow_pyr_lk(
                &prev[v],
                &gray,
                &points[v],
                &mut next,
                &mut status,
                &mut err,
                win,
                lk.levels,
                criteria,
                0,
                1e-4,
            )?;
            std::mem::swap(&mut points[v], &mut next);
            std::mem::swap(&mut prev[v], &mut gray);
        }
        peer.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let ((o50, o99), (p50, p99)) = (stats(ours), stats(peer));
    println!(
        "tracker bench: bread_on_plate, {n} object points, 2 views 640x480, {} frames",
        frames - 1
    );
    println!("{:<36} {:>8} {:>8}", "per stereo frame (ms)", "p50", "p99");
    println!(
        "{:<36} {:>8.2} {:>8.2}",
        "pp-tracker objects (LK+corners+pose)", o50, o99
    );
    println!(
        "{:<36} {:>8.2} {:>8.2}",
        "bare OpenCV pyramidal LK", p50, p99
    );
    println!(
        "{:<36} {:>8.2} {:>8.2}",
        "ratio ours / bare",
        o50 / p50,
        o99 / p99
    );
    println!("{:<36} {:>8} {:>8.2}", "goal p99 (issue 5)", "", 5.0);

    // A lost body searched for again (`reacquire_every = 5`): the first frame, blank frames
    // until the bodies are lost, then the scene of another seed (the bodies elsewhere) for 30
    // frames, paced at 15 Hz as the service gets them. The search runs on a worker thread; the
    // peer is the search itself (correspondence in both views, on one body's matches), which
    // ran on the frame before.
    world.reset(1001, Split::Train);
    let (mut ma, mut mb) = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
    world.render(0, &mut ma)?;
    world.render(1, &mut mb)?;
    let mut searching = make(5)?;
    searching.process([&views[0][0], &views[0][1]], None)?;
    let blank = vec![90u8; W * H * 3];
    for _ in 0..=REST_FRAMES + 1 {
        searching.process([&blank, &blank], None)?;
    }
    // Let a search started on the blank frames end: the measured ones start from rest.
    std::thread::sleep(Duration::from_millis(500));
    let before = searching.reacquisitions;
    let mut during = Vec::with_capacity(30);
    for _ in 0..30 {
        let t = Instant::now();
        searching.process([&ma, &mb], None)?;
        let spent = t.elapsed();
        during.push(spent.as_secs_f64() * 1e3);
        std::thread::sleep(Duration::from_millis(66).saturating_sub(spent));
    }
    let searches = searching.reacquisitions - before;
    let mut c = FeatureCorrespondence::new(CorrespondenceParams::default(), &reference)?;
    let groups = task.rigid_groups();
    c.set_bodies(
        &(0..n)
            .map(|i| groups.iter().position(|g| g.contains(&i)))
            .collect::<Vec<_>>(),
    );
    let mut gray = [Mat::default(), Mat::default()];
    for (rgb, g) in [&ma, &mb].into_iter().zip(&mut gray) {
        rgb_to_gray(rgb, W, H, g)?;
    }
    let mut search = Vec::with_capacity(5);
    for _ in 0..5 {
        let t = Instant::now();
        for (v, g) in gray.iter().enumerate() {
            c.transfer(v, g, Support::OnBody, &Mat::default())?;
        }
        search.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let ((d50, d99), (s50, s99)) = (stats(during), stats(search));
    println!("while a lost body is searched for ({searches} searches in 30 frames)");
    println!(
        "{:<36} {:>8.2} {:>8.2}",
        "pp-tracker frame, search on a worker", d50, d99
    );
    println!(
        "{:<36} {:>8.2} {:>8.2}",
        "the search itself (was on the frame)", s50, s99
    );
    Ok(())
}
