//! The learned policy (`backend = "onnx"`): a Point Policy exported by `training/` (BAKU with
//! point inputs, DESIGN 6 and 10), run with ONNX Runtime.
//!
//! Per cycle: the observation's robot points, object points and gripper state join the 10-step
//! history (padded by repetition at the start), normalised with the model's statistics into
//! (N+1) x 30 tokens; the model predicts every token's next 20 steps; the robot points are
//! de-normalised and temporally ensembled (ACT, k = 0.01), the ensembled points back-tracked to
//! the end-effector target; the gripper is the newest chunk's gripper token, element 0,
//! de-normalised, through the reference's hysteresis. Nothing allocates once started.
//!
//! At start-up the model, its statistics (`<model>.stats.json`) and its card
//! (`<model>.card.json`) are checked against each other and against the configuration: a
//! mismatch stops the service naming the file and what differs. At run time a cycle whose
//! object points are missing, whose inference fails, or whose output is not finite or far
//! outside the training range publishes no target ([`PolicyFault`]).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3};
use pp_geometry::backtrack::{BackTracker, reference_reset_orientation};
use pp_geometry::ensemble::{Chunk, TemporalEnsembler};
use pp_geometry::gripper::GripperHysteresis;
use pp_geometry::normalize::NormStats;
use pp_geometry::observation::{ObservationBuilder, TOKEN_LEN};
use pp_geometry::pose_from_isometry;
use pp_runtime::onnx::{BoundRun, ExecutionProvider, OnnxModel};
use serde::Deserialize;
use sha2::{Digest, Sha256};
use shared_types::method::{CHUNK_LEN, HISTORY_LEN, MAX_OBJECT_POINTS, ROBOT_POINTS};
use shared_types::{ActionFrame, KeypointFrame, TrackingStatus};

use crate::card::ModelCard;
use crate::{PolicyBackend, PolicyFault};

/// Floats per output token: 20 steps x 3.
pub const OUTPUT_TOKEN_LEN: usize = CHUNK_LEN * 3;

/// A normalised output this far outside the training range's [0, 1] (a whole range beyond
/// it) is not a prediction to act on.
pub const MAX_NORMALISED_EXCURSION: f32 = 1.0;

/// `[policy.onnx]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxPolicyConfig {
    /// The exported model; its statistics and card are beside it.
    pub model: PathBuf,
    /// The object points the model takes (the tracker's `object_points`).
    pub object_points: u32,
    /// The task the model must be of (its card's `task`), when given.
    #[serde(default)]
    pub task: Option<String>,
    #[serde(default = "default_threads")]
    pub threads: usize,
    #[serde(default)]
    pub execution_provider: ExecutionProvider,
    /// Where the end effector is at reset (its orientation points the gripper down, the
    /// reference's `R_x(pi)`): the robot points back-tracking turns predictions into poses
    /// against, base frame, metres.
    #[serde(default = "default_reset_position")]
    pub reset_position_m: [f64; 3],
}

fn default_threads() -> usize {
    1
}

fn default_reset_position() -> [f64; 3] {
    [0.45, 0.0, 0.30]
}

/// What is wrong with a model at start-up: the file and the message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelError {
    pub path: PathBuf,
    pub message: String,
}

impl std::fmt::Display for ModelError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}

impl std::error::Error for ModelError {}

fn model_error(path: &Path, message: impl Into<String>) -> ModelError {
    ModelError {
        path: path.to_owned(),
        message: message.into(),
    }
}

pub struct OnnxPolicy {
    run: BoundRun,
    stats: NormStats,
    observation: ObservationBuilder,
    ensembler: TemporalEnsembler,
    backtracker: BackTracker,
    gripper: GripperHysteresis,
    objects: usize,
    tokens: usize,
    chunk: Box<Chunk>,
}

impl OnnxPolicy {
    /// Loads and checks the model of `cfg`.
    pub fn load(cfg: &OnnxPolicyConfig) -> Result<OnnxPolicy, ModelError> {
        let path = &cfg.model;
        let objects = cfg.object_points as usize;
        let tokens = ROBOT_POINTS + objects + 1;
        let card_path = ModelCard::path_beside(path);
        let card = ModelCard::load(&card_path).map_err(|(field, message)| {
            let at = if field.is_empty() {
                String::new()
            } else {
                format!("field `{field}`: ")
            };
            model_error(&card_path, format!("{at}{message}"))
        })?;
        if let Some(task) = &cfg.task
            && *task != card.task
        {
            return Err(model_error(
                &card_path,
                format!(
                    "field `task`: the model is of {:?}, the configuration runs {task:?}",
                    card.task
                ),
            ));
        }
        if card.object_points.len() != objects || card.tokens != tokens {
            return Err(model_error(
                &card_path,
                format!(
                    "field `object_points`: the model takes {} object points ({} tokens), the configuration has {objects}",
                    card.object_points.len(),
                    card.tokens
                ),
            ));
        }
        if card.history != HISTORY_LEN || card.chunk != CHUNK_LEN {
            return Err(model_error(
                &card_path,
                format!(
                    "history {} and chunk {}: the runtime runs history {HISTORY_LEN}, chunk {CHUNK_LEN}",
                    card.history, card.chunk
                ),
            ));
        }
        let stats_path = NormStats::path_beside(path);
        let stats = NormStats::load(&stats_path).map_err(|e| match e {
            pp_geometry::normalize::NormError::File { message, field, .. } if !field.is_empty() => {
                model_error(&stats_path, format!("field `{field}`: {message}"))
            }
            e => model_error(&stats_path, strip(&e.to_string(), &stats_path)),
        })?;
        if let Some(want) = &card.files.stats_sha256 {
            pinned(
                &stats_path,
                want,
                &card_path,
                "the statistics the model was trained with",
            )?;
        }
        // The model is pinned by its card: another file (swapped, changed on disk) is refused.
        pinned(
            path,
            &card.files.onnx_sha256,
            &card_path,
            "the model its card describes",
        )?;
        let model = OnnxModel::load(
            path,
            cfg.threads,
            cfg.execution_provider,
            "a Point Policy (tokens -> chunk)",
            &["tokens"],
            &["chunk"],
        )
        .map_err(|e| model_error(path, e.message))?;
        for (name, width) in [("tokens", TOKEN_LEN), ("chunk", OUTPUT_TOKEN_LEN)] {
            let dims = model.dims(name).unwrap_or_default();
            let fits = dims.len() == 3 && dims[1] == tokens as i64 && dims[2] == width as i64;
            if !fits {
                return Err(model_error(
                    path,
                    format!(
                        "{name} is {dims:?}; {objects} object points need [batch, {tokens}, {width}]"
                    ),
                ));
            }
        }
        let run = BoundRun::new(
            model,
            ("tokens", &[1, tokens, TOKEN_LEN]),
            ("chunk", &[1, tokens, OUTPUT_TOKEN_LEN]),
        )
        .map_err(|e| model_error(path, e.message))?;
        let reset = Isometry3::from_parts(
            Translation3::from(nalgebra::Vector3::from(cfg.reset_position_m)),
            reference_reset_orientation(),
        );
        Ok(OnnxPolicy {
            run,
            observation: ObservationBuilder::new(stats.clone(), objects)
                .map_err(|e| model_error(path, e.to_string()))?,
            stats,
            ensembler: TemporalEnsembler::new(),
            backtracker: BackTracker::from_reset_pose(&reset),
            gripper: GripperHysteresis::new(),
            objects,
            tokens,
            chunk: Box::new([[[0.0; 3]; ROBOT_POINTS]; CHUNK_LEN]),
        })
    }

    /// Object tokens per observation.
    pub fn object_points(&self) -> usize {
        self.objects
    }
}

fn strip(message: &str, path: &Path) -> String {
    let prefix = format!("{}: ", path.display());
    message.strip_prefix(&prefix).unwrap_or(message).to_owned()
}

impl PolicyBackend for OnnxPolicy {
    fn act(&mut self, obs: &KeypointFrame, action: &mut ActionFrame) -> Result<(), PolicyFault> {
        let n = self.objects;
        let tracking = obs.tracking;
        if obs.object_count as usize != n
            || n > MAX_OBJECT_POINTS
            || tracking == TrackingStatus::Lost as u32
            || tracking == TrackingStatus::Initialising as u32
        {
            return Err(PolicyFault::ObjectPoints);
        }
        let gripper = if obs.gripper_closed != 0 { 1.0 } else { -1.0 };
        self.observation
            .push(&obs.robot_points_m, &obs.object_points_m[..n], gripper)
            .map_err(|_| PolicyFault::ObjectPoints)?;
        self.observation
            .build(self.run.input())
            .map_err(|_| PolicyFault::Inference)?;
        let out = self.run.run().map_err(|_| PolicyFault::Inference)?;
        if out.iter().any(|v| !v.is_finite()) {
            return Err(PolicyFault::NonFinite);
        }
        let lo = -MAX_NORMALISED_EXCURSION;
        let hi = 1.0 + MAX_NORMALISED_EXCURSION;
        let robot_and_gripper = out[..ROBOT_POINTS * OUTPUT_TOKEN_LEN]
            .iter()
            .chain(&out[(self.tokens - 1) * OUTPUT_TOKEN_LEN..]);
        if robot_and_gripper.clone().any(|&v| v < lo || v > hi) {
            return Err(PolicyFault::OutOfRange);
        }
        for (p, token) in out
            .chunks_exact(OUTPUT_TOKEN_LEN)
            .take(ROBOT_POINTS)
            .enumerate()
        {
            for (s, xyz) in token.chunks_exact(3).enumerate() {
                let v = [f64::from(xyz[0]), f64::from(xyz[1]), f64::from(xyz[2])];
                self.chunk[s][p] = self.stats.denormalise(&v);
            }
        }
        let gripper_token = &out[(self.tokens - 1) * OUTPUT_TOKEN_LEN..];
        let ensembled = self.ensembler.step(&self.chunk);
        let pose = self
            .backtracker
            .pose(&ensembled)
            .map_err(|_| PolicyFault::OutOfRange)?;
        let close = self
            .gripper
            .update(self.stats.denormalise_gripper(f64::from(gripper_token[0])));
        action.target_pose = pose_from_isometry(&pose);
        action.gripper_close = u32::from(close);
        for s in 0..CHUNK_LEN {
            for p in 0..ROBOT_POINTS {
                action.chunk_robot_points_m[s][p] = self.chunk[s][p].map(|v| v as f32);
            }
            action.chunk_gripper[s] =
                self.stats.denormalise_gripper(f64::from(gripper_token[s])) as f32;
        }
        Ok(())
    }

    fn reset(&mut self) {
        self.observation.reset();
        self.ensembler.reset();
        self.gripper = GripperHysteresis::new();
    }

    fn name(&self) -> &'static str {
        "onnx"
    }
}

/// `path`'s bytes hash to `want` (SHA-256, hex), as the card at `card` says; else an error
/// naming the file and saying it is not `what`.
fn pinned(path: &Path, want: &str, card: &Path, what: &str) -> Result<(), ModelError> {
    let bytes = std::fs::read(path).map_err(|e| model_error(path, format!("cannot read: {e}")))?;
    let have: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    if have != want {
        return Err(model_error(
            path,
            format!(
                "not {what} (sha256 {}..., the card {} says {}...)",
                &have[..12],
                card.display(),
                &want[..want.len().min(12)]
            ),
        ));
    }
    Ok(())
}
