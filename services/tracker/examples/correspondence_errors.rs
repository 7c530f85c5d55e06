//! How well correspondence places an annotation on other instances of the object's kind, by
//! backend: SIFT (the default) and a learned dense-feature model (`--model`, the
//! `onnx_features` signature). The reference is the training instance at seed 1000, as the
//! tracker's accuracy tests have it; the targets are the training instance at other positions,
//! the novel instance (both splits) and drawn instances the correspondence model never saw.
//! Each annotated point of each view is transferred and compared with its true pixel.
//!
//! ```text
//! cargo run --release -p pp_tracker --example correspondence_errors -- --model models/correspondence/correspondence.onnx
//! ```
//!
//! One row per backend, task and target set: the median and p95 error of the points placed
//! (px), and the share placed. `--unseen-from N` takes the ten drawn instances from seed N
//! (default 1 000 500).

use std::path::PathBuf;

use nalgebra::Vector3;
use opencv::core::Mat;
use pp_sim::cameras::CameraRig;
use pp_sim::scene::{Instance, SceneSpec, UNSEEN_INSTANCES_FROM};
use pp_sim::tasks::{Split, Task};
use pp_sim::world::World;
use pp_tracker::correspond::{CorrespondenceParams, FeatureCorrespondence};
use pp_tracker::onnx_features::{OnnxCorrespondence, OnnxFeatureParams};
use pp_tracker::tracking::{Correspondence, Support, rgb_to_gray};

/// An instance at a scene seed's placement.
type Target = (Instance, u64, Split);

const W: usize = 640;
const H: usize = 480;

/// Both views of `instance` at `seed`'s placement: grey images and the points' true pixels.
fn views(task: Task, instance: Instance, seed: u64, split: Split) -> Vec<(Mat, Vec<[f32; 2]>)> {
    let rig = CameraRig::stereo();
    let cams = rig.calibration().cameras;
    let spec = SceneSpec {
        instance,
        ..SceneSpec::new(task)
    };
    let mut world = World::new(spec, rig).expect("the scene");
    world.reset(seed, split);
    let mut rgb = vec![0u8; W * H * 3];
    (0..2)
        .map(|view| {
            world.render(view, &mut rgb).expect("render");
            let mut gray = Mat::default();
            rgb_to_gray(&rgb, W, H, &mut gray).expect("grey");
            let pts = world
                .object_points()
                .iter()
                .map(|p| {
                    let px = cams[view].project(&Vector3::from(*p)).expect("in view");
                    [px.x as f32, px.y as f32]
                })
                .collect();
            (gray, pts)
        })
        .collect()
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let model = args
        .iter()
        .position(|a| a == "--model")
        .map(|i| PathBuf::from(&args[i + 1]));
    // The first drawn instance of the unseen set (tuning runs take one no report uses).
    let unseen_from = args
        .iter()
        .position(|a| a == "--unseen-from")
        .map_or(UNSEEN_INSTANCES_FROM + 500, |i| {
            args[i + 1].parse().expect("--unseen-from <instance seed>")
        });
    println!("| backend | task | targets | points | placed | median px | p95 px |");
    println!("|---|---|---|---|---|---|---|");
    for task in Task::ALL {
        let reference = views(task, Instance::Train, 1000, Split::Train);
        let mut backends: Vec<(&str, Box<dyn Correspondence>)> = vec![(
            "SIFT",
            Box::new(
                FeatureCorrespondence::new(CorrespondenceParams::default(), &reference)
                    .expect("SIFT"),
            ),
        )];
        if let Some(m) = &model {
            let params = OnnxFeatureParams {
                model: m.clone(),
                min_similarity: 0.6,
                ratio: 0.8,
                threads: 2,
            };
            backends.push((
                "learned",
                Box::new(OnnxCorrespondence::new(&params, &reference).expect("the model")),
            ));
        }
        let sets: Vec<(String, Vec<Target>)> = vec![
            (
                "training instance, held-out positions".into(),
                (0..5)
                    .map(|k| (Instance::Train, 21 + k, Split::HeldOut))
                    .collect(),
            ),
            (
                "novel instance, both splits".into(),
                (0..5)
                    .flat_map(|k| {
                        [
                            (Instance::Novel, 21 + k, Split::Train),
                            (Instance::Novel, 21 + k, Split::HeldOut),
                        ]
                    })
                    .collect(),
            ),
            (
                "10 unseen drawn instances".into(),
                (0..10)
                    .map(|k| (Instance::Drawn(unseen_from + k), 31 + k, Split::Train))
                    .collect(),
            ),
        ];
        let mut bodies = vec![None; reference[0].1.len()];
        for (b, group) in task.rigid_groups().iter().enumerate() {
            group.iter().for_each(|&i| bodies[i] = Some(b));
        }
        for (name, backend) in backends.iter_mut() {
            backend.set_bodies(&bodies);
            for (set, targets) in &sets {
                let (mut errors, mut total) = (Vec::new(), 0usize);
                for &(instance, seed, split) in targets {
                    for (view, (gray, truth)) in
                        views(task, instance, seed, split).iter().enumerate()
                    {
                        let placed = backend
                            .transfer(view, gray, Support::Around, &Mat::default())
                            .expect("transfer");
                        for (p, q) in truth.iter().zip(&placed) {
                            total += 1;
                            if let Some(q) = q {
                                errors.push(f64::from((p[0] - q[0]).hypot(p[1] - q[1])));
                            }
                        }
                    }
                }
                let share = errors.len() as f64 / total as f64;
                println!(
                    "| {name} | {} | {set} | {total} | {:.0} % | {:.1} | {:.1} |",
                    task.name(),
                    100.0 * share,
                    percentile(&mut errors.clone(), 0.5),
                    percentile(&mut errors, 0.95)
                );
            }
        }
    }
}
