//! ONNX: exporting multilayer perceptrons and running them through ONNX Runtime.
//!
//! ONNX Runtime is loaded dynamically (`ort`'s `load-dynamic`), from `ORT_DYLIB_PATH` or from
//! the project-local copy that `scripts/setup.sh` installs in `.cache/onnxruntime/`.

pub mod check;
pub mod export;
pub mod runtime;

pub use export::{Activation, DenseLayer, export_mlp};
pub use runtime::{OnnxMlp, OrtError, environment};
