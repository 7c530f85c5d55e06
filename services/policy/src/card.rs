//! The model card beside an exported policy (`<model>.card.json`, written by
//! `training/pointpolicy/export.py`): what the model is, what made it, and the files that belong
//! to it. The service reads the fields it checks the model against; the rest is for people.

use std::path::{Path, PathBuf};

use serde::Deserialize;

pub const FORMAT: &str = "pointpolicy-model-card";

#[derive(Debug, Clone, Deserialize)]
pub struct ModelCard {
    pub format: String,
    pub version: u32,
    pub task: String,
    pub object_points: Vec<String>,
    pub tokens: usize,
    pub history: usize,
    pub chunk: usize,
    pub files: CardFiles,
}

#[derive(Debug, Clone, Deserialize)]
pub struct CardFiles {
    /// SHA-256 of the ONNX file the card describes: the service runs that file and no other
    /// (a model swapped beside its card, a file changed on disk, are refused).
    pub onnx_sha256: String,
    /// SHA-256 of the statistics file the model was trained with: statistics of another model
    /// (another task, another dataset) do not match it.
    #[serde(default)]
    pub stats_sha256: Option<String>,
}

impl ModelCard {
    /// `policy.onnx` -> `policy.card.json`.
    pub fn path_beside(model: &Path) -> PathBuf {
        model.with_extension("card.json")
    }

    /// Reads a card; a mistake is `(field, message)`.
    pub fn load(path: &Path) -> Result<ModelCard, (String, String)> {
        let bytes =
            std::fs::read(path).map_err(|e| (String::new(), format!("cannot read: {e}")))?;
        Self::parse(&bytes)
    }

    /// A card's bytes; a mistake is `(field, message)`.
    pub fn parse(bytes: &[u8]) -> Result<ModelCard, (String, String)> {
        let mut de = serde_json::Deserializer::from_slice(bytes);
        let card: ModelCard = serde_path_to_error::deserialize(&mut de)
            .map_err(|e| (e.path().to_string(), e.inner().to_string()))?;
        if card.format != FORMAT || card.version != 1 {
            return Err((
                "format".into(),
                format!(
                    "expected {FORMAT:?} version 1, found {:?} version {}",
                    card.format, card.version
                ),
            ));
        }
        Ok(card)
    }
}
