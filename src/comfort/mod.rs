//! The cyclist-comfort model (MODEL.md section 3): training data, the autoencoder, metrics,
//! the served ONNX model and the comfort map it induces.

pub mod autoencoder;
pub mod dataset;
pub mod metrics;
pub mod model;
pub mod training;

pub use model::{Classification, ComfortLabel, ComfortModel};
pub use training::{TrainedComfort, TrainingReport, train_comfort};
