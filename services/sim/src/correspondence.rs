//! Ground-truth correspondence between instances of a kind: every rendered pixel of a task's
//! object gets its place in the kind's canonical frame, the object's own frame scaled by its
//! half sizes, so that a loaf's top-left corner is (1, 1, 1) on every loaf whatever its size.
//! Two pixels of two instances correspond where their canonical places are near. The annotated
//! points are defined the same way (their sites are shares of the sizes, [`crate::tasks`]), so
//! an annotation carries to another instance at the same canonical places.
//!
//! How: the view is rendered with depth, each pixel back-projected through the camera's
//! calibration into the base frame, and taken into each object's frame, where it belongs to
//! the object if it lies on its shape (within [`ON_SURFACE_M`]). The robot's hand, the table
//! and the background belong to none.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::tasks::{Dims, Task, dims};
use crate::world::{SimError, World};

/// How far from an object's shape a back-projected pixel may lie (the depth buffer's
/// rounding at the working distance, a millimetre or two) and still be the object's.
pub const ON_SURFACE_M: f64 = 0.003;

/// A point of the table plane or below is the table's, whatever it touches.
const ABOVE_TABLE_M: f64 = 0.0015;

/// One of a task's objects, as its canonical frame sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    /// Its MJCF body.
    pub body: &'static str,
    /// The body-frame point that is the canonical origin, and the half sizes that scale it.
    pub centre: [f64; 3],
    pub half: [f64; 3],
    /// Round across x and y (a cylinder), else a box.
    pub round: bool,
    /// How far its shape reaches above `centre + half` along z, in metres (a bottle's neck
    /// and cap).
    pub extra_top_m: f64,
}

/// The objects of `task` whose surfaces carry annotated points, in a fixed order (their
/// index + 1 is the object id of a pixel).
pub fn parts(task: Task, d: &Dims) -> Vec<Part> {
    match task {
        Task::BreadOnPlate => vec![
            Part {
                body: "bread",
                centre: [0.0; 3],
                half: d.bread,
                round: false,
                extra_top_m: 0.0,
            },
            Part {
                body: "plate",
                centre: [0.0; 3],
                half: [d.plate_radius, d.plate_radius, d.plate_half_height],
                round: d.plate_round,
                extra_top_m: 0.0,
            },
        ],
        Task::BottleUpright => vec![Part {
            body: "bottle",
            centre: [0.0; 3],
            half: [d.bottle_radius, d.bottle_radius, d.bottle_half_length],
            round: true,
            extra_top_m: 2.0 * d.neck_half_length + 0.012,
        }],
        Task::CloseDrawer => {
            let [cx, cy, cz] = d.cabinet;
            vec![
                // The drawer's front panel (the drawer body's origin is its centre).
                Part {
                    body: "drawer",
                    centre: [0.0; 3],
                    half: [0.01, cy - 0.008, cz - 0.012],
                    round: false,
                    extra_top_m: 0.0,
                },
                Part {
                    body: "cabinet",
                    centre: [cx, 0.0, cz],
                    half: [cx, cy, cz],
                    round: false,
                    extra_top_m: 0.0,
                },
            ]
        }
    }
}

impl Part {
    /// The canonical place of body-frame point `p`, if it lies on the part.
    pub fn canonical(&self, p: &Vector3<f64>) -> Option<[f32; 3]> {
        let q = p - Vector3::from(self.centre);
        let [a, b, c] = self.half;
        let e = ON_SURFACE_M;
        let across = if self.round {
            (q.x * q.x + q.y * q.y).sqrt() <= a + e
        } else {
            q.x.abs() <= a + e && q.y.abs() <= b + e
        };
        let along = q.z >= -c - e && q.z <= c + self.extra_top_m + e;
        (across && along).then(|| [(q.x / a) as f32, (q.y / b) as f32, (q.z / c) as f32])
    }
}

/// One view's ground truth at a stride: per cell, the object (0: none, else its index in
/// [`parts`] + 1) and its canonical place.
#[derive(Debug, Clone, PartialEq)]
pub struct CanonicalView {
    pub width: usize,
    pub height: usize,
    /// Pixels per cell; a cell's sample is its centre pixel.
    pub stride: usize,
    pub object: Vec<u8>,
    pub place: Vec<[f32; 3]>,
}

/// Renders view `view` of `world` (RGB into `rgb`) and its ground truth at `stride`.
pub fn render_canonical(
    world: &mut World,
    view: usize,
    stride: usize,
    rgb: &mut [u8],
) -> Result<CanonicalView, SimError> {
    let [w, h] = world.rig().image_size.map(|v| v as usize);
    let mut depth = vec![0f32; w * h];
    world.render_with_depth(view, rgb, &mut depth)?;
    let camera = world.rig().cameras[view].camera();
    let spec = *world.spec();
    let parts = parts(spec.task, &dims(spec.instance));
    let poses: Vec<Option<Isometry3<f64>>> = parts
        .iter()
        .map(|p| world.body_pose(p.body).map(|b| b.inverse()))
        .collect();
    let k = &camera.k;
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    let to_base = camera.base_to_camera.inverse();
    let (gw, gh) = (w / stride, h / stride);
    let mut out = CanonicalView {
        width: gw,
        height: gh,
        stride,
        object: vec![0; gw * gh],
        place: vec![[0.0; 3]; gw * gh],
    };
    for i in 0..gh {
        for j in 0..gw {
            let (u, v) = (j * stride + stride / 2, i * stride + stride / 2);
            let z = f64::from(depth[v * w + u]);
            let pc = Point3::new((u as f64 - cx) / fx * z, (v as f64 - cy) / fy * z, z);
            let base = to_base * pc;
            if base.z <= ABOVE_TABLE_M {
                continue;
            }
            for (n, (part, pose)) in parts.iter().zip(&poses).enumerate() {
                let Some(world_to_body) = pose else { continue };
                if let Some(c) = part.canonical(&(world_to_body * base).coords) {
                    out.object[i * gw + j] = n as u8 + 1;
                    out.place[i * gw + j] = c;
                    break;
                }
            }
        }
    }
    Ok(out)
}

/// Renders the drawn instances `seeds` of `task`, each at a placement of its own, and writes
/// each view as `<dir>/<seed>_<camera>.png` beside its ground truth `<seed>_<camera>.npz`
/// (`object` int32 [h, w], `place` float32 [h, w, 3], at `stride`): the correspondence
/// model's training data, and `<dir>/manifest.json`. Returns the files written.
pub fn write_dataset(
    task: Task,
    seeds: std::ops::Range<u64>,
    stride: usize,
    dir: &std::path::Path,
) -> Result<Vec<std::path::PathBuf>, crate::demo::DemoError> {
    use crate::demo::{DemoError, rgb_to_bgr_mat};
    let io = |path: &std::path::Path, e: std::io::Error| DemoError::Io {
        path: path.to_owned(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let mut written = Vec::new();
    for seed in seeds {
        let spec = crate::scene::SceneSpec {
            instance: crate::scene::Instance::Drawn(seed),
            ..crate::scene::SceneSpec::new(task)
        };
        let mut world = World::new(spec, crate::cameras::CameraRig::stereo())?;
        world.reset(seed, crate::tasks::Split::Train);
        let [w, h] = world.rig().image_size;
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        for view in 0..world.rig().cameras.len() {
            let truth = render_canonical(&mut world, view, stride, &mut rgb)?;
            let name = format!("{seed}_{}", world.rig().cameras[view].name);
            let png = dir.join(format!("{name}.png"));
            opencv::imgcodecs::imwrite_def(&png, &rgb_to_bgr_mat(&rgb, w as i32, h as i32)?)?;
            let mut npz = pp_geometry::npz::NpzWriter::default();
            let object: Vec<i32> = truth.object.iter().map(|&o| i32::from(o)).collect();
            npz.array("object", &[truth.height, truth.width], &object);
            let place: Vec<f32> = truth.place.iter().flatten().copied().collect();
            npz.array("place", &[truth.height, truth.width, 3], &place);
            let path = dir.join(format!("{name}.npz"));
            std::fs::write(&path, npz.finish()).map_err(|e| io(&path, e))?;
            written.extend([png, path]);
        }
    }
    // What a trainer needs to know of the files, and the one place that says which instances
    // it may not see.
    let manifest = dir.join("manifest.json");
    let text = serde_json::json!({
        "format": "pointpolicy-correspondence-views",
        "version": 1,
        "task": task.name(),
        "stride": stride,
        "parts": parts(task, &dims(crate::scene::Instance::Train)).iter().map(|p| p.body).collect::<Vec<_>>(),
        "unseen_instances_from": crate::scene::UNSEEN_INSTANCES_FROM,
    });
    std::fs::write(
        &manifest,
        serde_json::to_string_pretty(&text).expect("JSON"),
    )
    .map_err(|e| io(&manifest, e))?;
    written.push(manifest);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loafs_corner_is_the_same_canonical_place_on_every_loaf() {
        for d in [
            dims(crate::scene::Instance::Train),
            dims(crate::scene::Instance::Drawn(3)),
        ] {
            let bread = parts(Task::BreadOnPlate, &d)[0];
            let [a, b, c] = d.bread;
            let corner = bread.canonical(&Vector3::new(a, b, c)).unwrap();
            assert!(corner.iter().all(|v| (v - 1.0).abs() < 1e-6), "{corner:?}");
            assert_eq!(bread.canonical(&Vector3::new(a + 0.01, 0.0, 0.0)), None);
        }
    }
}
