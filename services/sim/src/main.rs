//! `pp-sim`: the simulator service (`pp-sim --config <file>`, as the launcher starts it) and
//! its tools: render a scene to PNG, write the calibration, record human demonstrations, run
//! one episode from a target sequence or a scripted plan.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use pp_sim::cameras::CameraRig;
use pp_sim::demo::{Codec, DEFAULT_DEMOS, DemoOptions, write_views};
use pp_sim::episode::run_plan;
use pp_sim::scene::{Instance, SceneSpec};
use pp_sim::script::{Outcome, PlanPlayer, Variation, parse_targets, plan};
use pp_sim::tasks::{Split, Task};
use pp_sim::world::{World, home_pose};
use shared_types::ServiceId;

#[derive(Parser)]
#[command(
    name = "pp-sim",
    about = "MuJoCo simulator of the Point Policy runtime"
)]
struct Cli {
    /// Run the `sim` service with this deployment file.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    tool: Option<Tool>,
}

#[derive(Clone, Copy, ValueEnum)]
enum TaskArg {
    CloseDrawer,
    BreadOnPlate,
    BottleUpright,
}

impl From<TaskArg> for Task {
    fn from(t: TaskArg) -> Task {
        match t {
            TaskArg::CloseDrawer => Task::CloseDrawer,
            TaskArg::BreadOnPlate => Task::BreadOnPlate,
            TaskArg::BottleUpright => Task::BottleUpright,
        }
    }
}

#[derive(clap::Args, Clone, Copy)]
struct SceneArgs {
    #[arg(long, value_enum)]
    task: TaskArg,
    /// Use the novel object instances.
    #[arg(long, conflicts_with = "instance_seed")]
    novel: bool,
    /// Use the instance drawn from this seed within the task's kind (seeds from 1000000 on are
    /// never used in training).
    #[arg(long)]
    instance_seed: Option<u64>,
    /// Start objects from the held-out positions.
    #[arg(long)]
    held_out: bool,
    #[arg(long)]
    distractors: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

impl SceneArgs {
    fn spec(&self) -> SceneSpec {
        SceneSpec {
            task: self.task.into(),
            instance: match (self.instance_seed, self.novel) {
                (Some(seed), _) => Instance::Drawn(seed),
                (None, true) => Instance::Novel,
                (None, false) => Instance::Train,
            },
            distractors: self.distractors,
            ..SceneSpec::new(self.task.into())
        }
    }
    fn split(&self) -> Split {
        if self.held_out {
            Split::HeldOut
        } else {
            Split::Train
        }
    }
}

#[derive(Subcommand)]
enum Tool {
    /// Render both views of a scene at reset to PNG files.
    Render {
        #[command(flatten)]
        scene: SceneArgs,
        #[arg(long, default_value = "target/sim/render")]
        out: PathBuf,
    },
    /// Render both views of the ArUco calibration board above the table, with its board file
    /// and the cameras' true calibration (the check of `pp-calibrate`).
    Board {
        #[arg(long, default_value = "target/sim/board")]
        out: PathBuf,
    },
    /// Render each camera's views of the ChArUco board held at a dozen poses
    /// (`<out>/<camera>/NN.png`), with the board file and the cameras' true calibration (the
    /// check of `pp-intrinsics`).
    Charuco {
        #[arg(long, default_value = "target/sim/charuco")]
        out: PathBuf,
    },
    /// Render drawn instances with their ground-truth correspondence, the correspondence
    /// model's training data: per instance and view `<out>/<seed>_<camera>.png` and `.npz`
    /// (`object` [h, w], `place` [h, w, 3]: each cell's object and its canonical place).
    Correspondence {
        #[arg(long, value_enum)]
        task: TaskArg,
        /// The first instance seed (from 1000000 on: instances kept from training).
        #[arg(long, default_value_t = 0)]
        from: u64,
        #[arg(long, default_value_t = 100)]
        count: u64,
        /// Pixels per ground-truth cell.
        #[arg(long, default_value_t = 4)]
        stride: usize,
        #[arg(long, default_value = "target/sim/correspondence")]
        out: PathBuf,
    },
    /// Write the cameras' calibration in the project's format.
    Calibration {
        #[arg(long, default_value = "target/sim/calibration.json")]
        out: PathBuf,
    },
    /// Record scripted human demonstrations (videos, landmarks, reference annotation).
    Demos {
        #[command(flatten)]
        scene: SceneArgs,
        #[arg(long, default_value_t = DEFAULT_DEMOS)]
        count: usize,
        #[arg(long, default_value = "target/sim/demos")]
        out: PathBuf,
        /// Lossless FFV1 videos instead of Motion JPEG (about 10x larger).
        #[arg(long)]
        lossless: bool,
    },
    /// Run one lockstep episode and print its summary (JSON).
    Episode {
        #[command(flatten)]
        scene: SceneArgs,
        /// Targets as CSV lines `t_s,x,y,z,qx,qy,qz,qw,close`; without it, the scripted plan.
        #[arg(long)]
        targets: Option<PathBuf>,
        /// The scripted plan's ending.
        #[arg(long, default_value = "success")]
        outcome: String,
        /// Write the 1 kHz trajectory (commanded and measured) as CSV.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Control cycles a second (a deployment's `control_rate_hz`).
        #[arg(long, default_value_t = shared_types::method::CONTROL_RATE_HZ)]
        control_rate_hz: f64,
    },
}

fn main() {
    let cli = Cli::parse();
    match cli.tool {
        None if cli.config.is_some() => {
            // Mesa's software renderer takes every core by default; the service leaves the
            // others to the pipeline it serves (override with LP_NUM_THREADS).
            if std::env::var_os("LP_NUM_THREADS").is_none() {
                // SAFETY: no other thread exists yet.
                unsafe { std::env::set_var("LP_NUM_THREADS", "1") };
            }
            pp_runtime::exit_on_error(ServiceId::Sim, pp_sim::service::run)
        }
        None => {
            eprintln!("error: pp-sim: give --config <file> (the service) or a tool (see --help)");
            std::process::exit(2)
        }
        Some(tool) => {
            if let Err(e) = run_tool(tool) {
                eprintln!("error: pp-sim: {e}");
                std::process::exit(1)
            }
        }
    }
}

fn run_tool(tool: Tool) -> Result<(), Box<dyn std::error::Error>> {
    match tool {
        Tool::Render { scene, out } => {
            let mut world = World::new(scene.spec(), CameraRig::stereo())?;
            world.reset(scene.seed, scene.split());
            for path in write_views(&mut world, &out)? {
                println!("{}", path.display());
            }
        }
        Tool::Board { out } => {
            let spec = SceneSpec {
                board: true,
                ..SceneSpec::new(Task::BreadOnPlate)
            };
            let mut world = World::new(spec, CameraRig::stereo())?;
            world.reset(0, Split::Train);
            for path in write_views(&mut world, &out)? {
                println!("{}", path.display());
            }
            pp_sim::board::board().save(&out.join("board.json"))?;
            CameraRig::stereo()
                .calibration()
                .save(&out.join("calibration.json"))?;
            println!("{}", out.join("board.json").display());
        }
        Tool::Charuco { out } => {
            for path in pp_sim::demo::write_charuco_views(&out)? {
                println!("{}", path.display());
            }
        }
        Tool::Correspondence {
            task,
            from,
            count,
            stride,
            out,
        } => {
            let task: Task = task.into();
            let dir = out.join(task.name());
            let files =
                pp_sim::correspondence::write_dataset(task, from..from + count, stride, &dir)?;
            println!("{} files in {}", files.len(), dir.display());
        }
        Tool::Calibration { out } => {
            if let Some(dir) = out.parent() {
                std::fs::create_dir_all(dir)?;
            }
            CameraRig::stereo().calibration().save(&out)?;
            println!("{}", out.display());
        }
        Tool::Demos {
            scene,
            count,
            out,
            lossless,
        } => {
            let opts = DemoOptions {
                task: scene.task.into(),
                instance: scene.spec().instance,
                distractors: scene.distractors,
                count,
                seed: scene.seed,
                codec: if lossless { Codec::Ffv1 } else { Codec::Mjpg },
            };
            for d in pp_sim::demo::record(&out, &opts)? {
                println!(
                    "{} frames={} success={}",
                    d.dir.display(),
                    d.frames,
                    d.success
                );
            }
        }
        Tool::Episode {
            scene,
            targets,
            outcome,
            log,
            control_rate_hz,
        } => {
            let mut world = World::new(scene.spec(), CameraRig::stereo())?;
            let placement = world.reset(scene.seed, scene.split());
            let player = match targets {
                Some(path) => {
                    let text = std::fs::read_to_string(&path)
                        .map_err(|e| format!("{}: {e}", path.display()))?;
                    PlanPlayer::new(home_pose(), parse_targets(&path, &text)?)
                }
                None => {
                    let outcome = match outcome.as_str() {
                        "success" => Outcome::Success,
                        "failure" => Outcome::Failure,
                        o => {
                            return Err(
                                format!("--outcome: success or failure, found {o:?}").into()
                            );
                        }
                    };
                    PlanPlayer::new(
                        home_pose(),
                        plan(
                            &placement,
                            scene.spec().instance,
                            outcome,
                            &Variation::none(),
                            &home_pose(),
                        ),
                    )
                }
            };
            let mut rows = String::new();
            let summary = run_plan(&mut world, &player, 1.0, control_rate_hz, |w, k| {
                if log.is_some() {
                    let (c, m) = (
                        w.commanded_pose().translation.vector,
                        w.ee_pose().translation.vector,
                    );
                    rows.push_str(&format!(
                        "{:.4},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.5}\n",
                        (k + 1) as f64 / control_rate_hz,
                        c.x,
                        c.y,
                        c.z,
                        m.x,
                        m.y,
                        m.z,
                        w.gripper_width()
                    ));
                }
            });
            if let Some(path) = log {
                std::fs::write(
                    &path,
                    format!("t_s,cmd_x,cmd_y,cmd_z,x,y,z,width_m\n{rows}"),
                )?;
            }
            println!(
                "{}",
                serde_json::json!({
                    "task": summary.task.name(), "seed": summary.seed, "placement": format!("{placement:?}"),
                    "success": summary.success, "measure": summary.measure, "time_s": summary.time_s,
                    "cycles": summary.cycles, "collisions": summary.collisions, "grasp_assists": summary.grasp_assists,
                })
            );
        }
    }
    Ok(())
}
