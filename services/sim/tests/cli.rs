//! The `pp-sim` tools as a user runs them: render to PNG, run an episode from a target file,
//! clear errors for a bad target file; and the benchmark runs.

use std::process::Command;

fn pp_sim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pp-sim"))
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("pp-sim-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn render_writes_one_png_per_view() {
    let out = tmp("render");
    let o = pp_sim()
        .args([
            "render",
            "--task",
            "close-drawer",
            "--novel",
            "--distractors",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for view in ["cam_left", "cam_right"] {
        let png = std::fs::read(out.join(format!("{view}.png"))).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(
            png.len() > 50_000,
            "a textured scene, not a blank image: {} bytes",
            png.len()
        );
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn an_episode_runs_from_a_target_file_and_a_bad_file_is_named() {
    let dir = tmp("episode");
    // Push the drawer of seed 1 shut: the targets a policy would send, with the hand's reach.
    let targets = dir.join("targets.csv");
    std::fs::write(
        &targets,
        "t_s,x,y,z,qx,qy,qz,qw,close\n\
         1.5,0.45,0.14,0.28,1,0,0,0,1\n\
         3.0,0.50,0.14,0.08,1,0,0,0,1\n\
         5.0,0.67,0.14,0.08,1,0,0,0,1\n\
         6.0,0.55,0.14,0.08,1,0,0,0,1\n",
    )
    .unwrap();
    let log = dir.join("log.csv");
    let o = pp_sim()
        .args([
            "episode",
            "--task",
            "close-drawer",
            "--seed",
            "1",
            "--targets",
        ])
        .arg(&targets)
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["task"], "close_drawer");
    assert_eq!(s["success"], true, "{s}");
    let rows = std::fs::read_to_string(&log).unwrap().lines().count();
    assert!(rows > 40, "one log row per cycle: {rows}");

    std::fs::write(&targets, "1.0,0.45,0.0,0.3,1,0,0,0\n").unwrap();
    let o = pp_sim()
        .args(["episode", "--task", "close-drawer", "--targets"])
        .arg(&targets)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("targets.csv: line 1: expected 9 finite numbers"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_benchmark_reports_render_time_and_lockstep_rate() {
    let o = Command::new(env!("CARGO_BIN_EXE_sim-bench"))
        .args(["--renders", "3", "--cycles", "3", "--python", ""])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("stereo render, pp-sim (ms)") && out.contains("lockstep cycles/s"),
        "{out}"
    );
}

#[test]
fn render_of_a_drawn_instance_and_its_ground_truth_correspondence() {
    let out = tmp("drawn");
    let o = pp_sim()
        .args([
            "render",
            "--task",
            "bottle-upright",
            "--instance-seed",
            "1000002",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let drawn = std::fs::read(out.join("cam_left.png")).unwrap();
    let o = pp_sim()
        .args(["render", "--task", "bottle-upright", "--out"])
        .arg(out.join("train"))
        .output()
        .unwrap();
    assert!(o.status.success());
    assert_ne!(
        drawn,
        std::fs::read(out.join("train/cam_left.png")).unwrap()
    );

    let o = pp_sim()
        .args([
            "correspondence",
            "--task",
            "bread-on-plate",
            "--from",
            "4",
            "--count",
            "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dir = out.join("bread_on_plate");
    for view in ["cam_left", "cam_right"] {
        assert!(dir.join(format!("4_{view}.png")).exists());
        let npz =
            pp_geometry::npz::read_npz(&std::fs::read(dir.join(format!("4_{view}.npz"))).unwrap())
                .unwrap();
        assert_eq!(npz["object"].shape, [120, 160]);
        assert_eq!(npz["place"].shape, [120, 160, 3]);
        let objects = &npz["object"].data;
        for id in [1.0, 2.0] {
            assert!(
                objects.iter().filter(|&&o| o == id).count() > 20,
                "object {id} in view {view}"
            );
        }
    }
}
