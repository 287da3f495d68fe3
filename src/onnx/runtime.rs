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
    /// A model that does not meet the contract it was loaded for.
    #[error("{0}")]
    Contract(String),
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

/// A session of a serialised model with one intra-op thread; `load_err` says why the model
/// did not load.
fn session(bytes: &[u8], load_err: impl FnOnce(ort::Error) -> OrtError) -> Result<Session, OrtError> {
    let env = environment()?;
    Session::builder(env)
        .map_err(runtime_err)?
        .with_intra_threads(1)
        .map_err(runtime_err)?
        .commit_from_memory(bytes)
        .map_err(load_err)
}

impl OnnxMlp {
    /// Loads a serialised model whose input has `inputs` columns.
    pub fn from_bytes(bytes: &[u8], inputs: usize) -> Result<Self, OrtError> {
        Ok(Self { session: Mutex::new(session(bytes, runtime_err)?), inputs })
    }

    /// Loads a serialised model that must meet this contract: one input, named `input`, of
    /// 32-bit floats shaped `[batch, inputs]` with a free batch dimension, and a first output
    /// of 32-bit floats shaped `[batch, outputs]`, also with a free batch; probe batches of
    /// one and three observations must give finite numbers of that shape. What is wrong is
    /// said in [`OrtError::Contract`].
    pub fn with_contract(bytes: &[u8], input: &str, inputs: usize, outputs: usize) -> Result<Self, OrtError> {
        use ort::value::{TensorElementType, ValueType};
        let session = session(bytes, |e| OrtError::Contract(format!("not a model ONNX Runtime can load: {e}")))?;
        let contract = |m: String| Err(OrtError::Contract(m));
        let shape = |t: &ValueType| match t {
            ValueType::Tensor { ty: TensorElementType::Float32, shape, .. } => Some(shape.to_vec()),
            _ => None,
        };
        let dims = |d: &[i64]| {
            let each: Vec<String> = d.iter().map(|&n| if n < 0 { "batch".into() } else { n.to_string() }).collect();
            format!("[{}]", each.join(", "))
        };
        let ins = session.inputs();
        if ins.len() != 1 {
            let names: Vec<&str> = ins.iter().map(|i| i.name()).collect();
            return contract(format!("it has {} inputs ({names:?}); the contract is one, `{input}`", ins.len()));
        }
        if ins[0].name() != input {
            return contract(format!("its input is named `{}`; the contract names it `{input}`", ins[0].name()));
        }
        match shape(ins[0].dtype()) {
            None => return contract(format!("input `{input}` is {}, not a tensor of float32", ins[0].dtype())),
            Some(d) if d.len() != 2 || (d[1] >= 0 && d[1] != inputs as i64) => {
                return contract(format!("input `{input}` has shape {}; the contract is [batch, {inputs}]", dims(&d)));
            }
            Some(d) if d[0] >= 0 => {
                return contract(format!(
                    "input `{input}` has a fixed batch of {}; export it with a free (symbolic) batch dimension",
                    d[0]
                ));
            }
            Some(_) => {}
        }
        let Some(out) = session.outputs().first() else { return contract("it has no output".into()) };
        match shape(out.dtype()) {
            None => return contract(format!("output `{}` is {}, not a tensor of float32", out.name(), out.dtype())),
            Some(d) if d.len() != 2 || (d[1] >= 0 && d[1] != outputs as i64) || d[0] >= 0 => {
                return contract(format!(
                    "output `{}` has shape {}; the contract is [batch, {outputs}] (one score per action, a free batch \
                     dimension)",
                    out.name(),
                    dims(&d)
                ));
            }
            Some(_) => {}
        }
        let model = Self { session: Mutex::new(session), inputs };
        // Probes of one and three observations, answered in shape and finite: a model whose
        // batch is stuck, or that fails to run, is refused here.
        for n in [1, 3] {
            let x = Array2::from_shape_fn((n, inputs), |(i, j)| 0.1 * (i as f32 + 1.0) * (j as f32 - 3.0));
            let probe = model
                .run(x.view())
                .map_err(|e| OrtError::Contract(format!("it fails on a batch of {n} observations: {e}")))?;
            if probe.dim() != (n, outputs) {
                return contract(format!(
                    "on a batch of {n} observations it answers shape {:?}; the contract is [{n}, {outputs}]",
                    probe.shape()
                ));
            }
            if probe.iter().any(|v| !v.is_finite()) {
                return contract(format!("it answers non-finite scores on a batch of {n} observations"));
            }
        }
        Ok(model)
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
