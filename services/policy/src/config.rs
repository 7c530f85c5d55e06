//! The `[policy]` section.
//!
//! ```toml
//! [policy]
//! backend = "onnx"                    # or "scripted" ([policy.scripted])
//! [policy.onnx]
//! model = "models/bread_on_plate/bread_on_plate.onnx"   # .stats.json and .card.json beside it
//! object_points = 10
//! task = "bread_on_plate"             # optional: the card must say this task
//! threads = 1
//! execution_provider = "cpu"          # "cuda", "tensorrt": need an ONNX Runtime with them
//! reset_position_m = [0.45, 0.0, 0.30]
//! [policy.python]                     # backend = "python" (crate::python)
//! interpreter = ".deps/python-venv/bin/python"
//! policy = "python/examples/circle_policy.py:CirclePolicy"
//! ```

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range, required};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

use crate::onnx::OnnxPolicyConfig;
use crate::python::PythonPolicyConfig;
use crate::scripted::ScriptedConfig;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Scripted,
    /// A trained Point Policy (`[policy.onnx]`).
    Onnx,
    /// A policy written in Python (`[policy.python]`): the process becomes the Python host.
    Python,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    #[serde(default = "default_backend")]
    pub backend: Backend,
    #[serde(default)]
    pub scripted: ScriptedConfig,
    #[serde(default)]
    pub onnx: Option<OnnxPolicyConfig>,
    #[serde(default)]
    pub python: Option<PythonPolicyConfig>,
    /// Test only (the fault matrix): hold each ActionFrame until this long after its cycle's
    /// capture, to put the cycle a set time before or after its deadline.
    #[serde(default)]
    pub test_delay_until_ms: Option<f64>,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_backend() -> Backend {
    Backend::Scripted
}

/// The policy `backend` names, with its settings.
#[derive(Debug, Clone, Copy)]
pub enum Model<'a> {
    Scripted(&'a ScriptedConfig),
    Onnx(&'a OnnxPolicyConfig),
    Python(&'a PythonPolicyConfig),
}

impl PolicyConfig {
    /// The configured policy and its section; the error names the missing setting.
    pub fn model(&self) -> Result<Model<'_>, FieldError> {
        Ok(match self.backend {
            Backend::Scripted => Model::Scripted(&self.scripted),
            Backend::Onnx => Model::Onnx(required(
                &self.onnx,
                "onnx.model",
                "expected the model file for backend = \"onnx\"",
            )?),
            Backend::Python => Model::Python(required(
                &self.python,
                "python.policy",
                "expected the policy class for backend = \"python\"",
            )?),
        })
    }
}

impl Validate for PolicyConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("scripted.radius_m", self.scripted.radius_m, 0.0, 0.3)?;
        if let Some(ms) = self.test_delay_until_ms {
            check_range("test_delay_until_ms", ms, 0.0, 5000.0)?;
        }
        check_range(
            "scripted.period_cycles",
            self.scripted.period_cycles,
            2,
            100_000,
        )?;
        for (i, c) in self.scripted.center_m.iter().enumerate() {
            check_range(&format!("scripted.center_m[{i}]"), *c, -1.5, 1.5)?;
        }
        self.model()?;
        if let Some(o) = &self.onnx {
            check_range(
                "onnx.object_points",
                o.object_points,
                1,
                shared_types::method::MAX_OBJECT_POINTS as u32,
            )?;
            check_range("onnx.threads", o.threads, 1, 64)?;
            for (i, c) in o.reset_position_m.iter().enumerate() {
                check_range(&format!("onnx.reset_position_m[{i}]"), *c, -1.5, 1.5)?;
            }
        }
        match &self.python {
            Some(p) if !p.policy_is_well_formed() => {
                return Err(FieldError::new(
                    "python.policy",
                    format!(
                        "expected \"package.module:Class\" or \"file.py:Class\", found {:?}",
                        p.policy
                    ),
                ));
            }
            _ => {}
        }
        self.realtime.validate_nested()
    }
}

impl ServiceSection for PolicyConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
