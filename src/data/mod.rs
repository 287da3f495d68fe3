//! Cyclist events: the SPMD importer, the synthetic generator and the shared types, and the
//! settings of extraction (the configuration's `[data]` section).

pub mod event;
pub mod scene;
pub mod settings;
pub mod smoothing;
pub mod spmd;
pub mod synthetic;

pub use settings::{DataConfig, GeneratorConfig, ImportBounds, TransversalSign};
