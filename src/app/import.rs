//! Storing what an SPMD import read: the one step `cyclesafe data import-spmd` and the
//! service's import job share (reading comes first, so that each can report progress and the
//! job can stop between the two).

use std::path::Path;

use crate::config::Config;
use crate::data::event::CyclistEvent;
use crate::data::spmd::ImportReport;
use crate::store::events::{self, ImportOutcome, NewDataset};
use crate::store::{Store, StoreError};

/// Stores the events read from `dir` as a dataset of `source` (all or nothing), recording the
/// configuration's `[data]` section and `extra` as its parameters, and reassigns the splits.
pub async fn store_import(
    config: &Config,
    store: &Store,
    source: &'static str,
    dir: &Path,
    found: &[CyclistEvent],
    report: &ImportReport,
    extra: serde_json::Value,
) -> Result<ImportOutcome, StoreError> {
    let mut parameters = serde_json::json!({ "data": config.data });
    if let (Some(p), Some(e)) = (parameters.as_object_mut(), extra.as_object()) {
        p.extend(e.clone());
    }
    let dataset = NewDataset::from_report(source, dir, report, parameters);
    events::import(store, &dataset, found, super::split_settings(config)).await
}
