//! The calibration files the simulator writes describe its cameras to within a pixel: marker
//! spheres at known base-frame positions, projected through the written-and-reloaded
//! calibration, land within 1 px of where the renderer drew them.

use pp_geometry::calibration::Calibration;
use pp_sim::cameras::CameraRig;
use pp_sim::scene::{MARKERS, SceneSpec};
use pp_sim::tasks::Task;
use pp_sim::world::World;

/// Centroids of the connected regions of pure red (the self-lit markers).
fn red_blobs(rgb: &[u8], w: usize, h: usize) -> Vec<(f64, f64, usize)> {
    let red = |i: usize| rgb[3 * i] > 200 && rgb[3 * i + 1] < 60 && rgb[3 * i + 2] < 60;
    let mut seen = vec![false; w * h];
    let mut blobs = Vec::new();
    for start in 0..w * h {
        if seen[start] || !red(start) {
            continue;
        }
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        let mut stack = vec![start];
        seen[start] = true;
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            sx += x as f64;
            sy += y as f64;
            n += 1;
            let mut push = |j: usize| {
                if !seen[j] && red(j) {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                push(i - 1);
            }
            if x + 1 < w {
                push(i + 1);
            }
            if y > 0 {
                push(i - w);
            }
            if y + 1 < h {
                push(i + w);
            }
        }
        blobs.push((sx / n as f64, sy / n as f64, n));
    }
    blobs
}

#[test]
fn markers_project_within_one_pixel_through_the_written_calibration() {
    let rig = CameraRig::stereo();
    let dir = std::env::temp_dir().join(format!("pp-sim-calib-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("calibration.json");
    rig.calibration().save(&path).unwrap();
    let calibration = Calibration::load(&path).expect("the written file loads");

    let mut spec = SceneSpec::new(Task::BreadOnPlate);
    spec.markers = true;
    let mut world = World::new(spec, rig.clone()).unwrap();
    let [w, h] = rig.image_size.map(|v| v as usize);
    let mut image = vec![0u8; w * h * 3];
    for (view, cam) in calibration.cameras.iter().enumerate() {
        world.render(view, &mut image).unwrap();
        let blobs = red_blobs(&image, w, h);
        assert!(
            blobs.len() >= MARKERS.len(),
            "{}: red regions {blobs:?}, markers at {:?}",
            cam.name,
            MARKERS.map(|(_, p)| cam.project(&p.into()))
        );
        for (name, p) in MARKERS {
            let px = cam
                .project(&p.into())
                .unwrap_or_else(|| panic!("{name} behind {}", cam.name));
            let (bx, by, n) = blobs
                .iter()
                .copied()
                .min_by(|a, b| {
                    let da = (a.0 - px.x).hypot(a.1 - px.y);
                    let db = (b.0 - px.x).hypot(b.1 - px.y);
                    da.total_cmp(&db)
                })
                .unwrap();
            let err = (bx - px.x).hypot(by - px.y);
            assert!(n >= 8, "{name} in {}: only {n} pixels", cam.name);
            assert!(
                err < 1.0,
                "{name} in {}: drawn at ({bx:.2}, {by:.2}), projected at ({:.2}, {:.2}): {err:.2} px",
                cam.name,
                px.x,
                px.y
            );
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
