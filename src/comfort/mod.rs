//! The cyclist-comfort model (docs/model.md section 3): training data, features, the autoencoder,
//! reference detectors, metrics, the served ONNX model and the comfort map it induces.

pub mod autoencoder;
pub mod dataset;
pub mod features;
pub mod map;
pub mod metrics;
pub mod model;
pub mod reference;
pub mod settings;
pub mod training;

pub use features::{Feature, InputMap, Normalisation, Sample};
pub use map::ComfortMapReport;
pub use model::{Classification, ComfortLabel, ComfortModel};
pub use settings::{AugmentationConfig, AutoencoderConfig, ComfortConfig, ComfortMapSource, ThresholdConfig};
pub use training::{ThresholdRule, ThresholdStates, TrainedComfort, TrainingReport, train_comfort};
