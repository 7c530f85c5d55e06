//! Loading an ONNX model for a tracker backend: `pp_runtime::onnx` (ONNX Runtime from
//! ORT_DYLIB_PATH, the inputs and outputs checked against the signature the backend runs),
//! every failure an error naming the file.

use std::path::Path;

use pp_runtime::onnx::{ExecutionProvider, OnnxModel};

use crate::tracking::VisionError;

pub(crate) fn onnx_error(path: &Path, what: impl std::fmt::Display) -> VisionError {
    VisionError::Onnx(format!("{}: {what}", path.display()))
}

pub(crate) type Model = OnnxModel;

/// `signature`: what the model must be (for the message), and its input and output names.
pub(crate) fn load(
    path: &Path,
    threads: usize,
    signature: &str,
    inputs: &[&str],
    outputs: &[&str],
) -> Result<Model, VisionError> {
    OnnxModel::load(
        path,
        threads,
        ExecutionProvider::Cpu,
        signature,
        inputs,
        outputs,
    )
    .map_err(|e| VisionError::Onnx(e.to_string()))
}
