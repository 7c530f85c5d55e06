//! The ground truth of correspondence (`pp_sim::correspondence`): where an annotated point of
//! a task's object is seen, the pixel's canonical place is the point's own, on the training
//! instance and on drawn ones alike; the canonical places of a part's pixels span its shape;
//! and background pixels belong to no object.

use nalgebra::Vector3;
use pp_sim::cameras::CameraRig;
use pp_sim::correspondence::{Part, parts, render_canonical};
use pp_sim::scene::{Instance, SceneSpec};
use pp_sim::tasks::{Split, Task, dims};
use pp_sim::world::World;

/// The part an annotated point lies on, and its canonical place there.
fn site_canonical(world: &World, parts: &[Part], site: [f64; 3]) -> Option<(usize, [f32; 3])> {
    parts.iter().enumerate().find_map(|(n, p)| {
        let to_body = world.body_pose(p.body)?.inverse();
        let local = to_body * nalgebra::Point3::from(site);
        p.canonical(&local.coords).map(|c| (n, c))
    })
}

#[test]
fn an_annotated_point_is_seen_at_its_canonical_place_on_every_instance() {
    for task in Task::ALL {
        for instance in [
            Instance::Train,
            Instance::Drawn(11),
            Instance::Drawn(1_000_021),
        ] {
            let spec = SceneSpec {
                instance,
                ..SceneSpec::new(task)
            };
            let mut world = World::new(spec, CameraRig::stereo()).unwrap();
            world.reset(5, Split::Train);
            let parts = parts(task, &dims(instance));
            let [w, h] = world.rig().image_size.map(|v| v as usize);
            let mut rgb = vec![0u8; w * h * 3];
            let (mut seen, mut matched) = (0, 0);
            for view in 0..2 {
                let truth = render_canonical(&mut world, view, 1, &mut rgb).unwrap();
                let camera = world.rig().cameras[view].camera();
                for site in world.object_points() {
                    let (part, expected) = site_canonical(&world, &parts, site)
                        .unwrap_or_else(|| panic!("{task:?}: {site:?} on no part"));
                    let Some(px) = camera.project(&Vector3::from(site)) else {
                        continue;
                    };
                    let (u, v) = (px.x.round() as usize, px.y.round() as usize);
                    if u >= w || v >= h || truth.object[v * w + u] == 0 {
                        continue; // outside the view, or hidden
                    }
                    seen += 1;
                    let got = truth.place[v * w + u];
                    let off: f32 = (0..3)
                        .map(|a| (got[a] - expected[a]).abs())
                        .fold(0.0, f32::max);
                    if truth.object[v * w + u] as usize == part + 1 && off < 0.25 {
                        matched += 1;
                    }
                }
                // The part's pixels span its shape: corners of the top face and the middle.
                let on_first: Vec<&[f32; 3]> = truth
                    .place
                    .iter()
                    .zip(&truth.object)
                    .filter(|(_, o)| **o == 1)
                    .map(|(p, _)| p)
                    .collect();
                assert!(
                    on_first.len() > 200,
                    "{task:?} {instance:?} view {view}: {} pixels",
                    on_first.len()
                );
                let spread = |a: usize| {
                    let (lo, hi) = on_first.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
                        (lo.min(p[a]), hi.max(p[a]))
                    });
                    hi - lo
                };
                assert!(
                    spread(0) > 1.0 && spread(1) > 1.0,
                    "{task:?} {instance:?} view {view}"
                );
                // The image corners are background.
                assert_eq!(truth.object[0], 0);
                assert!(truth.place.iter().flatten().all(|v| v.is_finite()));
            }
            assert!(
                seen >= task.object_points().len(),
                "{task:?} {instance:?}: {seen} seen"
            );
            assert_eq!(
                matched, seen,
                "{task:?} {instance:?}: {matched} of {seen} at their place"
            );
        }
    }
}
