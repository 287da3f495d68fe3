//! Cyclist events: the SPMD importer, the synthetic generator and the shared types.

pub mod event;
pub mod smoothing;
pub mod spmd;
pub mod synthetic;
