//! Demonstration processing speed, per stage, in stereo frames per second, with the `recorded`
//! hand landmarks and with MediaPipe Hands, beside the demonstrations' own rate (20 Hz: the
//! real time a lab records in). One scripted demo of *bread on plate* (about 230 stereo frames,
//! Motion JPEG), recorded first; the tracker's settings of the simulator deployment.
//!
//!   cargo bench -p pp_demos --bench processing [-- --demos 2]

use std::path::Path;
use std::time::Instant;

use pp_demos::hands::HandLandmarks;
use pp_demos::hands::mediapipe::MediaPipeBackend;
use pp_demos::hands::recorded::RecordedHands;
use pp_demos::input::DemoSet;
use pp_demos::process::{DEFAULT_SUBSAMPLE, ProcessOptions, StageTimes, process_demo};
use pp_runtime::config::ConfigFile;
use pp_sim::demo::{Codec, DEMO_FPS, DemoOptions, record};
use pp_sim::scene::Instance;
use pp_sim::tasks::Task;
use pp_tracker::config::TrackerConfig;

fn stats(v: &[f64]) -> (f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99), s.iter().sum::<f64>() / s.len() as f64)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let demos: usize = args
        .iter()
        .position(|a| a == "--demos")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let root = std::env::temp_dir().join(format!("pp-demos-bench-{}", std::process::id()));
    let task = Task::BreadOnPlate;
    record(
        &root,
        &DemoOptions {
            task,
            instance: Instance::Train,
            distractors: false,
            count: demos,
            seed: 800,
            codec: Codec::Mjpg,
        },
    )?;
    let set = DemoSet::open(&root.join(task.name()), None, None, None)?;
    let tracker = ConfigFile::read(&repo.join("deploy/config/sim.toml"))?
        .section::<TrackerConfig>("tracker")?;
    let opts = ProcessOptions {
        subsample: DEFAULT_SUBSAMPLE,
        tracker,
    };
    let backends: Vec<Box<dyn HandLandmarks>> = vec![
        Box::new(RecordedHands::new()),
        Box::new(MediaPipeBackend::load(&repo.join("models/mediapipe"))?),
    ];
    println!(
        "demonstration processing, {} ({demos} demo(s)), stereo frames per second (mean), ms per stereo frame",
        task.name()
    );
    println!(
        "backend    stage                    p50 ms   p99 ms   frames/s   x real time ({DEMO_FPS} Hz)"
    );
    for mut backend in backends {
        let mut times = StageTimes::default();
        let started = Instant::now();
        let mut note = String::new();
        for demo in &set.demos {
            match process_demo(&set, demo, backend.as_mut(), &opts, &mut times) {
                Ok(t) => {
                    note += &format!(
                        " {}: hand found on {} of {} frames;",
                        t.name,
                        t.raw_frames - t.hand_reused,
                        t.raw_frames
                    )
                }
                // The frames were processed (and timed) before the demo was refused.
                Err(pp_demos::DemoError::Input { message, .. }) => {
                    note += &format!(" refused: {message};")
                }
                Err(e) => return Err(e.into()),
            }
        }
        let wall = started.elapsed().as_secs_f64();
        for (stage, v) in times.stages() {
            let (p50, p99, mean) = stats(v);
            let fps = 1e3 / mean.max(1e-9);
            println!(
                "{:<10} {stage:<22} {p50:>8.2} {p99:>8.2} {fps:>10.1} {:>12.1}",
                backend.name(),
                fps / DEMO_FPS
            );
        }
        let fps = times.decode_ms.len() as f64 / wall;
        println!(
            "{:<10} {:<22} {:>8} {:>8} {fps:>10.1} {:>12.1}",
            backend.name(),
            "all, wall clock",
            "",
            "",
            fps / DEMO_FPS
        );
    }
    std::fs::remove_dir_all(&root).ok();
    Ok(())
}
