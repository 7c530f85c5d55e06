//! Normalisation statistics of a policy (DESIGN 6): per-axis min and max over every robot and
//! object 3D track of the training set, `x' = (x - min) / (max - min + 1e-5)`; de-normalised
//! as the reference does, `x * (max - min) + min`. The gripper uses min -2, max 2. The reference
//! does not store them; here they ship beside the model, `<model>.stats.json`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Added to the range in `normalise` (the reference's epsilon).
pub const RANGE_EPS: f64 = 1e-5;

pub const FORMAT: &str = "pointpolicy-norm-stats";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormStats {
    pub format: String,
    pub version: u32,
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
    pub gripper_min: f64,
    pub gripper_max: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NormError {
    #[error("no points to compute statistics from")]
    Empty,
    #[error("point {0} is not finite")]
    NonFinite(usize),
    #[error("{path}: {field}: {message}")]
    File {
        path: PathBuf,
        field: String,
        message: String,
    },
}

impl NormStats {
    /// The statistics of every point of a data set (robot and object tracks of all episodes).
    pub fn from_points<'a>(
        points: impl IntoIterator<Item = &'a [f64; 3]>,
    ) -> Result<NormStats, NormError> {
        let (mut min, mut max) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let mut n = 0;
        for (i, p) in points.into_iter().enumerate() {
            if !p.iter().all(|v| v.is_finite()) {
                return Err(NormError::NonFinite(i));
            }
            for a in 0..3 {
                min[a] = min[a].min(p[a]);
                max[a] = max[a].max(p[a]);
            }
            n += 1;
        }
        if n == 0 {
            return Err(NormError::Empty);
        }
        Ok(NormStats {
            format: FORMAT.into(),
            version: 1,
            min_m: min,
            max_m: max,
            gripper_min: -2.0,
            gripper_max: 2.0,
        })
    }

    pub fn normalise(&self, p: &[f64; 3]) -> [f64; 3] {
        std::array::from_fn(|a| {
            (p[a] - self.min_m[a]) / (self.max_m[a] - self.min_m[a] + RANGE_EPS)
        })
    }

    pub fn denormalise(&self, p: &[f64; 3]) -> [f64; 3] {
        std::array::from_fn(|a| p[a] * (self.max_m[a] - self.min_m[a]) + self.min_m[a])
    }

    pub fn normalise_gripper(&self, g: f64) -> f64 {
        (g - self.gripper_min) / (self.gripper_max - self.gripper_min + RANGE_EPS)
    }

    pub fn denormalise_gripper(&self, g: f64) -> f64 {
        g * (self.gripper_max - self.gripper_min) + self.gripper_min
    }

    /// Where the statistics of `model` live: `policy.onnx` -> `policy.stats.json`.
    pub fn path_beside(model: &Path) -> PathBuf {
        model.with_extension("stats.json")
    }

    pub fn save(&self, path: &Path) -> Result<(), NormError> {
        let text = serde_json::to_string_pretty(self).expect("stats serialise");
        std::fs::write(path, text).map_err(|e| NormError::File {
            path: path.into(),
            field: String::new(),
            message: format!("cannot write: {e}"),
        })
    }

    pub fn load(path: &Path) -> Result<NormStats, NormError> {
        let bytes = std::fs::read(path).map_err(|e| NormError::File {
            path: path.into(),
            field: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(path, &bytes)
    }

    /// Statistics in `bytes`, read from `path` (named in errors).
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<NormStats, NormError> {
        let err = |field: &str, message: String| NormError::File {
            path: path.into(),
            field: field.into(),
            message,
        };
        let mut de = serde_json::Deserializer::from_slice(bytes);
        let s: NormStats = serde_path_to_error::deserialize(&mut de)
            .map_err(|e| err(&e.path().to_string(), e.inner().to_string()))?;
        if s.format != FORMAT || s.version != 1 {
            return Err(err(
                "format",
                format!(
                    "expected {FORMAT:?} version 1, found {:?} version {}",
                    s.format, s.version
                ),
            ));
        }
        for a in 0..3 {
            if !(s.min_m[a].is_finite() && s.max_m[a].is_finite()) || s.min_m[a] > s.max_m[a] {
                return Err(err(
                    &format!("min_m[{a}]"),
                    format!(
                        "expected finite min <= max, found {} and {}",
                        s.min_m[a], s.max_m[a]
                    ),
                ));
            }
        }
        // Not `<` alone: a NaN bound must fail too.
        if s.gripper_min.partial_cmp(&s.gripper_max) != Some(std::cmp::Ordering::Less) {
            return Err(err(
                "gripper_min",
                format!(
                    "expected gripper_min < gripper_max, found {} and {}",
                    s.gripper_min, s.gripper_max
                ),
            ));
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_normalise_into_the_unit_box_and_back() {
        let pts = [[0.2, -0.3, 0.0], [0.8, 0.3, 0.5], [0.5, 0.0, 0.25]];
        let s = NormStats::from_points(&pts).unwrap();
        assert_eq!((s.min_m, s.max_m), ([0.2, -0.3, 0.0], [0.8, 0.3, 0.5]));
        let n = s.normalise(&pts[1]);
        assert!(n.iter().all(|v| *v < 1.0 && *v > 0.9999));
        let back = s.denormalise(&n);
        // The reference's de-normalisation omits the epsilon: a 1e-5 relative error remains.
        assert!((back[0] - 0.8).abs() < 1e-5 && (back[0] - 0.8).abs() > 0.0);
        assert!((s.normalise_gripper(2.0) - 4.0 / (4.0 + 1e-5)).abs() < 1e-15);
        assert_eq!(s.denormalise_gripper(0.5), 0.0);
        assert_eq!(NormStats::from_points(&[]), Err(NormError::Empty));
        assert_eq!(
            NormStats::from_points(&[[0.0, f64::NAN, 0.0]]),
            Err(NormError::NonFinite(0))
        );
    }

    #[test]
    fn saved_beside_the_model_and_validated_on_load() {
        let dir = std::env::temp_dir().join(format!("pp-stats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let model = dir.join("policy.onnx");
        let path = NormStats::path_beside(&model);
        assert_eq!(path.file_name().unwrap(), "policy.stats.json");
        let s = NormStats::from_points(&[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]).unwrap();
        s.save(&path).unwrap();
        assert_eq!(NormStats::load(&path).unwrap(), s);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        v["min_m"][2] = 5.0.into();
        std::fs::write(&path, v.to_string()).unwrap();
        let e = NormStats::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("policy.stats.json") && e.contains("min_m[2]"),
            "{e}"
        );
    }
}
