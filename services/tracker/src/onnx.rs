//! Loading an ONNX model for a tracker backend: ONNX Runtime from ORT_DYLIB_PATH (scripts/env.sh),
//! a session on the file, its inputs and outputs checked against the signature the backend runs,
//! every failure an error naming the file.

use std::path::{Path, PathBuf};

use ort::environment::Environment;
use ort::session::Session;

use crate::tracking::VisionError;

pub(crate) fn onnx_error(path: &Path, what: impl std::fmt::Display) -> VisionError {
    VisionError::Onnx(format!("{}: {what}", path.display()))
}

pub(crate) struct Model {
    pub session: Session,
    _environment: Environment,
    pub path: PathBuf,
}

impl Model {
    /// `signature`: what the model must be (for the message), and its input and output names.
    pub fn load(
        path: &Path,
        threads: usize,
        signature: &str,
        inputs: &[&str],
        outputs: &[&str],
    ) -> Result<Model, VisionError> {
        if !path.is_file() {
            return Err(onnx_error(path, "no such file"));
        }
        let environment = ort::init().build().map_err(|e| onnx_error(path, e))?;
        let session = Session::builder(&environment)
            .map_err(|e| onnx_error(path, e))?
            .with_intra_threads(threads)
            .map_err(|e| onnx_error(path, e))?
            .commit_from_file(path)
            .map_err(|e| onnx_error(path, e))?;
        let names = |v: &[ort::value::Outlet]| -> Vec<String> {
            v.iter().map(|o| o.name().to_string()).collect()
        };
        let (have_in, have_out) = (names(session.inputs()), names(session.outputs()));
        for (what, want, have) in [("input", inputs, &have_in), ("output", outputs, &have_out)] {
            for w in want {
                if !have.iter().any(|h| h == w) {
                    return Err(onnx_error(
                        path,
                        format!("no {what} {w:?} (the model has {have:?}): not {signature}"),
                    ));
                }
            }
        }
        Ok(Model {
            session,
            _environment: environment,
            path: path.to_owned(),
        })
    }

    pub fn error(&self, what: impl std::fmt::Display) -> VisionError {
        onnx_error(&self.path, what)
    }
}
