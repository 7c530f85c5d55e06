//! The `[tracker]` section.

use pp_runtime::ServiceSection;
use pp_runtime::config::{FieldError, Validate, check_range};
use pp_runtime::realtime::RealtimeConfig;
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Object points of the task; 0 until object tracking is built.
    #[serde(default)]
    pub object_points: u32,
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

impl Validate for TrackerConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("object_points", self.object_points, 0, 0)?;
        self.realtime.validate_nested()
    }
}

impl ServiceSection for TrackerConfig {
    fn realtime(&self) -> &RealtimeConfig {
        &self.realtime
    }
}
