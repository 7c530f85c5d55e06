//! ONNX models for the services: ONNX Runtime (`libonnxruntime`, loaded from `ORT_DYLIB_PATH`,
//! scripts/env.sh) through ort; a session whose inputs and outputs are checked against what the
//! caller runs, every failure an error naming the file; and a bound run ([`BoundRun`]) that
//! reads a preallocated input tensor and writes a preallocated output tensor without allocating:
//! ort's safe `Session::run` makes a C string of every input and output name on every call.

use std::ffi::CString;
use std::path::{Path, PathBuf};

use ort::AsPointer;
use ort::environment::Environment;
use ort::memory::Allocator;
use ort::session::Session;
use ort::value::Tensor;
use serde::Deserialize;

/// Where a model runs (`execution_provider` in a service's ONNX section).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExecutionProvider {
    /// ONNX Runtime's own CPU kernels (the PyPI wheel `scripts/setup.sh` installs has only these).
    #[default]
    Cpu,
    /// NVIDIA CUDA: needs an ONNX Runtime built with it (the `onnxruntime-gpu` wheel) and a GPU.
    /// Not tested here: the development machines have no GPU.
    Cuda,
    /// NVIDIA TensorRT, likewise untested here.
    TensorRt,
}

/// A model that cannot be used: its file and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct OnnxError {
    pub path: PathBuf,
    pub message: String,
}

/// ONNX Runtime's environment: one per process, ever (ort refuses a second even after the
/// first is dropped), shared by every model the process loads.
fn environment() -> Result<Environment, String> {
    static ENVIRONMENT: std::sync::OnceLock<Result<Environment, String>> =
        std::sync::OnceLock::new();
    ENVIRONMENT
        .get_or_init(|| {
            library()?;
            ort::init().build().map_err(|e| e.to_string())
        })
        .clone()
}

/// The ONNX Runtime library ort is to load: ort panics when the dynamic load fails, so a
/// missing library is found here first and said in one line.
fn library() -> Result<PathBuf, String> {
    match std::env::var_os("ORT_DYLIB_PATH") {
        None => Err(
            "ORT_DYLIB_PATH is not set: it names ONNX Runtime's libonnxruntime.so \
                     (scripts/env.sh; the systemd units set it)"
                .into(),
        ),
        Some(p) if Path::new(&p).is_file() => Ok(PathBuf::from(p)),
        Some(p) => Err(format!(
            "ORT_DYLIB_PATH={}: no such file (ONNX Runtime's libonnxruntime.so)",
            Path::new(&p).display()
        )),
    }
}

fn error(path: &Path, message: impl std::fmt::Display) -> OnnxError {
    OnnxError {
        path: path.to_owned(),
        message: message.to_string(),
    }
}

/// A loaded model and its session.
pub struct OnnxModel {
    pub session: Session,
    _environment: Environment,
    pub path: PathBuf,
}

impl OnnxModel {
    /// Loads `path` to run on `threads` intra-op threads of `provider`; `signature` says what
    /// the model must be (for the message), `inputs` and `outputs` the names it must have.
    pub fn load(
        path: &Path,
        threads: usize,
        provider: ExecutionProvider,
        signature: &str,
        inputs: &[&str],
        outputs: &[&str],
    ) -> Result<OnnxModel, OnnxError> {
        if !path.is_file() {
            return Err(error(path, "no such file"));
        }
        let environment = environment().map_err(|e| error(path, e))?;
        let mut builder = Session::builder(&environment)
            .map_err(|e| error(path, e))?
            .with_intra_threads(threads)
            .map_err(|e| error(path, e))?;
        let dispatch = match provider {
            ExecutionProvider::Cpu => None,
            ExecutionProvider::Cuda => Some(ort::ep::CUDA::default().build().error_on_failure()),
            ExecutionProvider::TensorRt => {
                Some(ort::ep::TensorRT::default().build().error_on_failure())
            }
        };
        if let Some(ep) = dispatch {
            builder = builder
                .with_execution_providers([ep])
                .map_err(|e| error(path, format!("execution provider {provider:?}: {e}")))?;
        }
        let session = builder.commit_from_file(path).map_err(|e| error(path, e))?;
        let names = |v: &[ort::value::Outlet]| -> Vec<String> {
            v.iter().map(|o| o.name().to_string()).collect()
        };
        let (have_in, have_out) = (names(session.inputs()), names(session.outputs()));
        for (what, want, have) in [("input", inputs, &have_in), ("output", outputs, &have_out)] {
            for w in want {
                if !have.iter().any(|h| h == w) {
                    return Err(error(
                        path,
                        format!("no {what} {w:?} (the model has {have:?}): not {signature}"),
                    ));
                }
            }
        }
        Ok(OnnxModel {
            session,
            _environment: environment,
            path: path.to_owned(),
        })
    }

    /// The declared dimensions of input (or output) `name`; -1 for a dynamic one.
    pub fn dims(&self, name: &str) -> Option<Vec<i64>> {
        self.session
            .inputs()
            .iter()
            .chain(self.session.outputs())
            .find(|o| o.name() == name)
            .and_then(|o| o.dtype().tensor_shape())
            .map(|s| s.iter().copied().collect())
    }

    pub fn error(&self, message: impl std::fmt::Display) -> OnnxError {
        error(&self.path, message)
    }
}

/// One f32 input and one f32 output of fixed shapes, in tensors made once: [`Self::input`] is
/// written in place, [`Self::run`] runs the model into the output without allocating.
pub struct BoundRun {
    model: OnnxModel,
    input: Tensor<f32>,
    output: Tensor<f32>,
    names: [CString; 2],
}

impl BoundRun {
    pub fn new(
        model: OnnxModel,
        input: (&str, &[usize]),
        output: (&str, &[usize]),
    ) -> Result<BoundRun, OnnxError> {
        let alloc = Allocator::default();
        let make = |shape: &[usize]| {
            Tensor::<f32>::new(&alloc, shape.to_vec()).map_err(|e| model.error(e))
        };
        let (input_tensor, output_tensor) = (make(input.1)?, make(output.1)?);
        let cname = |n: &str| CString::new(n).map_err(|e| model.error(e));
        let names = [cname(input.0)?, cname(output.0)?];
        let mut bound = BoundRun {
            model,
            input: input_tensor,
            output: output_tensor,
            names,
        };
        bound.input().fill(0.0);
        // One run at start-up: a model that cannot run these shapes fails here, not mid-cycle.
        bound.run()?;
        Ok(bound)
    }

    /// The input tensor's values, row-major, to fill before [`Self::run`].
    pub fn input(&mut self) -> &mut [f32] {
        self.input.extract_tensor_mut().1
    }

    /// Runs the model; the output tensor's values, row-major. Allocation-free (but for the
    /// message of a failed run).
    pub fn run(&mut self) -> Result<&[f32], OnnxError> {
        let api = ort::api();
        let input_names = [self.names[0].as_ptr()];
        let output_names = [self.names[1].as_ptr()];
        let inputs = [self.input.ptr()];
        let mut outputs = [self.output.ptr_mut()];
        // SAFETY: the session, both values and both names outlive the call (all are fields of
        // `self`, borrowed for it); the arrays hold one valid pointer each, as their lengths
        // say; the output value is a preallocated tensor of the shape the model produces, so
        // ONNX Runtime writes into it and does not replace it; no other thread uses the
        // session (`&mut self`).
        let status = unsafe {
            (api.Run)(
                self.model.session.ptr().cast_mut(),
                std::ptr::null(),
                input_names.as_ptr(),
                inputs.as_ptr(),
                1,
                output_names.as_ptr(),
                1,
                outputs.as_mut_ptr(),
            )
        };
        if !status.0.is_null() {
            // SAFETY: a non-null status from Run is a valid OrtStatus that we own and release
            // once, after copying its message.
            let message = unsafe {
                let text = std::ffi::CStr::from_ptr((api.GetErrorMessage)(status.0))
                    .to_string_lossy()
                    .into_owned();
                (api.ReleaseStatus)(status.0);
                text
            };
            return Err(self.model.error(format!("inference failed: {message}")));
        }
        Ok(self.output.extract_tensor().1)
    }

    pub fn model(&self) -> &OnnxModel {
        &self.model
    }
}
