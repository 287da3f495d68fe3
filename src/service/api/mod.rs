//! One module per resource.

pub mod comfort;
pub mod events;
pub mod ops;
pub mod safety;
