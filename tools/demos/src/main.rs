//! `pp-demos`: recorded human demonstrations to the policy's dataset, and a look at a dataset.
//!
//! ```sh
//! pp-demos process target/sim/demos/bread_on_plate --out datasets/bread_on_plate.npz
//! pp-demos inspect datasets/bread_on_plate.npz --plots target/datasets/plots
//! ```
//!
//! A mistake in the input (a missing or unreadable video, views of different lengths, a
//! calibration or annotation of another task or camera set, a demo too short) is one line
//! naming the file, exit status 2, and nothing is written.

#![forbid(unsafe_code)]

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use pp_demos::DemoError;
use pp_demos::dataset::{Dataset, DatasetMeta, FORMAT, VERSION};
use pp_demos::hands::HandLandmarks;
use pp_demos::hands::mediapipe::MediaPipeBackend;
use pp_demos::hands::recorded::RecordedHands;
use pp_demos::input::DemoSet;
use pp_demos::inspect;
use pp_demos::process::{DEFAULT_SUBSAMPLE, ProcessOptions, StageTimes, check_demo, process_demo};
use pp_runtime::config::ConfigFile;
use pp_tracker::config::TrackerConfig;

#[derive(Parser)]
#[command(
    name = "pp-demos",
    about = "Human demonstrations to the Point Policy dataset"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum HandsArg {
    /// The 2D landmarks of each demo's landmarks.json.
    Recorded,
    /// MediaPipe Hands run on the videos (the models in --mediapipe-models).
    Mediapipe,
}

#[derive(Subcommand)]
enum Command {
    /// Processes a task's demonstrations into one dataset file.
    Process {
        /// The task's directory: one subdirectory per demonstration, `reference/` with the
        /// annotation.
        task_dir: PathBuf,
        /// The dataset file to write (NPZ).
        #[arg(long)]
        out: PathBuf,
        /// Where the hand landmarks come from.
        #[arg(long, value_enum, default_value_t = HandsArg::Recorded)]
        hands: HandsArg,
        /// The cameras' calibration (default: calibration.json above or in the task directory).
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// The task's annotation (default: <task dir>/reference/annotation.json).
        #[arg(long)]
        annotation: Option<PathBuf>,
        /// The task the demonstrations must be of (the annotation's `task`).
        #[arg(long)]
        task: Option<String>,
        /// A deployment file whose `[tracker]` section sets the object tracking (its
        /// calibration and annotation are replaced by the demonstrations').
        #[arg(long)]
        config: Option<PathBuf>,
        /// Keep every n-th frame (the reference: 20 Hz demonstrations, every 3rd).
        #[arg(long, default_value_t = DEFAULT_SUBSAMPLE)]
        subsample: usize,
        /// Where the MediaPipe Hands models are (`--hands mediapipe`).
        #[arg(long, default_value = "models/mediapipe")]
        mediapipe_models: PathBuf,
    },
    /// Judges a dataset made from the simulator's demonstrations against their ground truth.
    Judge { dataset: PathBuf },
    /// Prints a dataset's summary and writes a PNG of each demo's tracks.
    Inspect {
        dataset: PathBuf,
        /// Directory for the PNGs (none written without it).
        #[arg(long)]
        plots: Option<PathBuf>,
    },
}

fn main() {
    let cli = Cli::parse();
    // The tool says what is wrong with a video in one line of its own; OpenCV's back-ends
    // would print their attempts first.
    opencv::core::set_log_level(opencv::core::LogLevel::LOG_LEVEL_SILENT).ok();
    let result = match cli.command {
        Command::Process {
            task_dir,
            out,
            hands,
            calibration,
            annotation,
            task,
            config,
            subsample,
            mediapipe_models,
        } => process(
            &task_dir,
            &out,
            hands,
            calibration.as_deref(),
            annotation.as_deref(),
            task.as_deref(),
            config.as_deref(),
            subsample,
            &mediapipe_models,
        ),
        Command::Judge { dataset } => Dataset::load(&dataset).and_then(|d| {
            let demos = pp_demos::truth::judge(&d)?;
            println!(
                "{} ({}), against the simulator's ground truth",
                d.meta.task,
                dataset.display()
            );
            println!("demo         {}", pp_demos::truth::Accuracy::HEADER);
            let mut all = pp_demos::truth::Accuracy::default();
            for (name, acc) in &demos {
                println!("{name:<12} {}", acc.row());
                all.merge(acc);
            }
            println!("{:<12} {}", "all", all.row());
            Ok(())
        }),
        Command::Inspect { dataset, plots } => Dataset::load(&dataset).and_then(|d| {
            print!("{}", inspect::summary(&d));
            if let Some(dir) = plots {
                for p in inspect::plot_demos(&d, &dir)? {
                    println!("{}", p.display());
                }
            }
            Ok(())
        }),
    };
    if let Err(e) = result {
        eprintln!("error: pp-demos: {e}");
        std::process::exit(e.exit_status());
    }
}

fn tracker_config(config: Option<&std::path::Path>) -> Result<TrackerConfig, DemoError> {
    match config {
        Some(path) => {
            let file =
                ConfigFile::read(path).map_err(|e| DemoError::input(path, e.message.clone()))?;
            file.section::<TrackerConfig>("tracker").map_err(|e| {
                DemoError::input(
                    path,
                    format!("key `{}`: {}", e.key.unwrap_or_default(), e.message),
                )
            })
        }
        None => {
            let file = ConfigFile::parse(std::path::Path::new("<defaults>"), "[tracker]\n")
                .expect("an empty section parses");
            Ok(file
                .section::<TrackerConfig>("tracker")
                .expect("the defaults validate"))
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn process(
    task_dir: &std::path::Path,
    out: &std::path::Path,
    hands: HandsArg,
    calibration: Option<&std::path::Path>,
    annotation: Option<&std::path::Path>,
    task: Option<&str>,
    config: Option<&std::path::Path>,
    subsample: usize,
    mediapipe_models: &std::path::Path,
) -> Result<(), DemoError> {
    if subsample == 0 {
        return Err(DemoError::input(out, "--subsample must be at least 1"));
    }
    let set = DemoSet::open(task_dir, calibration, annotation, task)?;
    let opts = ProcessOptions {
        subsample,
        tracker: tracker_config(config)?,
    };
    // Every demo's videos are checked before the first frame is processed.
    for demo in &set.demos {
        check_demo(&set, demo, subsample)?;
    }
    let mut backend: Box<dyn HandLandmarks> = match hands {
        HandsArg::Recorded => Box::new(RecordedHands::new()),
        HandsArg::Mediapipe => Box::new(MediaPipeBackend::load(mediapipe_models)?),
    };
    let mut times = StageTimes::default();
    let started = std::time::Instant::now();
    let mut tracks = Vec::new();
    for (i, demo) in set.demos.iter().enumerate() {
        let t = process_demo(&set, demo, backend.as_mut(), &opts, &mut times)?;
        eprintln!(
            "pp-demos: {}/{} {}: {} frames -> {} steps, hand reused on {}, objects unknown on {}",
            i + 1,
            set.demos.len(),
            t.name,
            t.raw_frames,
            t.frames.len(),
            t.hand_reused,
            t.objects_unknown
        );
        tracks.push(t);
    }
    let wall = started.elapsed().as_secs_f64();
    let meta = DatasetMeta {
        format: FORMAT.into(),
        version: VERSION,
        task: set.task.clone(),
        point_names: set.annotation.point_names.clone(),
        groups: set.annotation.groups.clone(),
        views: set.view_names().map(str::to_owned).to_vec(),
        demo_fps: tracks.first().map_or(0.0, |t| t.fps),
        subsample,
        hands: backend.name().into(),
        calibration: set.calibration_path.display().to_string(),
        annotation: set.annotation_path.display().to_string(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        demos: Vec::new(),
    };
    let dataset = Dataset::from_tracks(meta, &tracks, &set.calibration_sha256)?;
    dataset.save(out)?;
    print!("{}", inspect::summary(&dataset));
    print!("{}", speed_table(&times, wall));
    println!("{}", out.display());
    Ok(())
}

/// Processing speed: per stage, milliseconds per stereo frame and frames per second.
fn speed_table(times: &StageTimes, wall_s: f64) -> String {
    let mut s = String::from("stage                  p50 ms   p99 ms   stereo frames/s\n");
    let frames = times.decode_ms.len();
    for (name, v) in times.stages() {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            v.get(((v.len().max(1) - 1) as f64 * p).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
        s += &format!(
            "{name:<20} {:>8.2} {:>8.2} {:>17.1}\n",
            q(0.5),
            q(0.99),
            1e3 / mean.max(1e-9)
        );
    }
    s += &format!(
        "all ({frames} frames in {wall_s:.1} s)                  {:>17.1}\n",
        frames as f64 / wall_s.max(1e-9)
    );
    s
}
