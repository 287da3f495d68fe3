//! The SPMD importer (docs/model.md section 6): streaming table reads and event extraction.

pub mod extract;
pub mod table;

pub use extract::{ImportReport, Opener, apply_filters, plain_open, read_spmd_dir};
pub use table::{TableError, TableKind};
