//! Artifacts on disk: written by `cyclesafe precompute`, verified when loaded.

pub mod comfort_artifact;
pub mod export;
pub mod policy_artifact;
pub mod settings;
pub mod storage;
pub mod value_artifact;

pub use comfort_artifact::{
    ComfortModelMeta, comfort_paths, load_comfort_model, read_comfort_meta, write_comfort_model,
};
pub use settings::{ArtifactsConfig, Configuration};
pub use value_artifact::{
    ArtifactError, FieldOrigin, ValueFunctionMeta, load_value_function, read_meta, sha256_hex, short, value_part,
    value_paths, write_value_function,
};
