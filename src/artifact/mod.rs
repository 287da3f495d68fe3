//! Artifacts on disk: written by `cyclesafe precompute`, verified when loaded.

pub mod value_artifact;

pub use value_artifact::{
    ArtifactError, ValueFunctionMeta, load_value_function, read_meta, value_paths, write_value_function,
};
