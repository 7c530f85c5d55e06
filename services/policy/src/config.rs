//! The `[policy]` section.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

use crate::scripted::ScriptedConfig;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Scripted,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    #[serde(default = "default_backend")]
    pub backend: Backend,
    #[serde(default)]
    pub scripted: ScriptedConfig,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_backend() -> Backend {
    Backend::Scripted
}

impl Validate for PolicyConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("scripted.radius_m", self.scripted.radius_m, 0.0, 0.3)?;
        check_range(
            "scripted.period_cycles",
            self.scripted.period_cycles,
            2,
            100_000,
        )?;
        for (i, c) in self.scripted.center_m.iter().enumerate() {
            check_range(&format!("scripted.center_m[{i}]"), *c, -1.5, 1.5)?;
        }
        self.realtime.validate_nested()
    }
}

impl ServiceSection for PolicyConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
