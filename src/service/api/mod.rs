//! One module per resource.

pub mod comfort;
pub mod events;
pub mod jobs;
pub mod ops;
pub mod pictures;
pub mod safety;
