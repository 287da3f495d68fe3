//! The ONNX Runtime environment (one per process) and a thread-safe MLP session.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ndarray::{Array2, ArrayView2};
use ort::environment::Environment;
use ort::session::Session;
use ort::value::TensorRef;

/// Why ONNX Runtime could not be used.
#[derive(Debug, thiserror::Error)]
pub enum OrtError {
    /// The shared library was not found.
    #[error(
        "ONNX Runtime is not installed: looked for {looked}; run `bash scripts/setup.sh` (it installs the library from the \
         onnxruntime wheel into .cache/onnxruntime/) or set ORT_DYLIB_PATH to a libonnxruntime.so of version 1.22 or newer"
    )]
    NotFound {
        /// The places looked at.
        looked: String,
    },
    /// The library or a model failed to load or run.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    /// Input of the wrong width.
    #[error("expected {expected} input columns, got {got}")]
    Width {
        /// The model's input width.
        expected: usize,
        /// What was given.
        got: usize,
    },
}

fn runtime_err(e: impl std::fmt::Display) -> OrtError {
    OrtError::Runtime(e.to_string())
}

/// Where the shared library may be: `ORT_DYLIB_PATH`, the project-local copy relative to the
/// working directory and to the executable, and the Docker image's location.
fn candidates() -> Vec<PathBuf> {
    let mut c = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        c.push(PathBuf::from(p));
        return c;
    }
    let local = Path::new(".cache/onnxruntime/libonnxruntime.so");
    if let Ok(cwd) = std::env::current_dir() {
        c.push(cwd.join(local));
    }
    if let Ok(exe) = std::env::current_exe() {
        // target/<profile>/cyclesafe (or target/<profile>/deps/test-binary) -> project root.
        for up in exe.ancestors().skip(1).take(4) {
            c.push(up.join(local));
        }
    }
    c.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(local));
    c.push(PathBuf::from("/opt/onnxruntime/lib/libonnxruntime.so"));
    c
}

/// The process's ONNX Runtime environment, loading the library on first use.
pub fn environment() -> Result<&'static Environment, OrtError> {
    /// Why the first load failed, kept for every later call.
    enum Failed {
        NotFound(String),
        Runtime(String),
    }
    static ENV: OnceLock<Result<Environment, Failed>> = OnceLock::new();
    let env = ENV.get_or_init(|| {
        let looked = candidates();
        let path = looked.iter().find(|p| p.exists()).ok_or_else(|| {
            Failed::NotFound(looked.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))
        })?;
        tracing::debug!("loading ONNX Runtime from {}", path.display());
        ort::init_from(path)
            .map_err(|e| Failed::Runtime(e.to_string()))?
            .with_name("cyclesafe")
            .build()
            .map_err(|e| Failed::Runtime(e.to_string()))
    });
    env.as_ref().map_err(|f| match f {
        Failed::NotFound(looked) => OrtError::NotFound { looked: looked.clone() },
        Failed::Runtime(m) => OrtError::Runtime(m.clone()),
    })
}

/// A loaded ONNX model with one `[batch, in]` float input and one `[batch, out]` output.
/// Runs are serialised by a mutex (ONNX Runtime sessions run with `&mut`); each run uses one
/// intra-op thread so that callers scale by running several models or batches.
pub struct OnnxMlp {
    session: Mutex<Session>,
    inputs: usize,
}

impl std::fmt::Debug for OnnxMlp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxMlp").field("inputs", &self.inputs).finish()
    }
}

impl OnnxMlp {
    /// Loads a serialised model whose input has `inputs` columns.
    pub fn from_bytes(bytes: &[u8], inputs: usize) -> Result<Self, OrtError> {
        let env = environment()?;
        let session = Session::builder(env)
            .map_err(runtime_err)?
            .with_intra_threads(1)
            .map_err(runtime_err)?
            .commit_from_memory(bytes)
            .map_err(runtime_err)?;
        Ok(Self { session: Mutex::new(session), inputs })
    }

    /// Runs the model on a batch.
    pub fn run(&self, x: ArrayView2<'_, f32>) -> Result<Array2<f32>, OrtError> {
        if x.ncols() != self.inputs {
            return Err(OrtError::Width { expected: self.inputs, got: x.ncols() });
        }
        let x = x.as_standard_layout();
        let input = TensorRef::from_array_view(&x).map_err(runtime_err)?;
        let mut session = self.session.lock().unwrap_or_else(|p| p.into_inner());
        let outputs = session.run(ort::inputs![input]).map_err(runtime_err)?;
        let y = outputs[0].try_extract_array::<f32>().map_err(runtime_err)?;
        let y = y.into_dimensionality::<ndarray::Ix2>().map_err(runtime_err)?;
        Ok(y.to_owned())
    }
}
