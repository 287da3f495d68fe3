//! The `import-spmd` kind: reads SPMD tables below an import root and stores their events;
//! the safe point for cancellation is after reading, before storing (the store write is
//! one transaction).

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::JobEnv;
use super::admission::{Door, Gate, Refusal};
use super::kinds::Kind;
use crate::data::spmd;
use crate::jobs::runner::{JobEnd, Lease, Outcome};
use crate::jobs::{Job, Standing};
use crate::store::events::ImportOutcome;

/// Import the SPMD tables in a directory on the server, below one of the configured
/// import roots (`service.import_roots`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ImportSpmd {
    /// Directory holding DataFrontTargets, DataWsu and DataLane.
    #[schema(min_length = 1, max_length = 4096)]
    pub dir: String,
}

impl Kind for ImportSpmd {
    const NAME: &'static str = "import-spmd";

    async fn admit<G: Gate>(self, door: &Door<'_, G>) -> Result<Self, Refusal> {
        // One answer for "not there" and "not allowed": a client learns nothing of the
        // server's files outside the import roots. The job keeps the folder as given:
        // whoever runs it resolves it below its own roots.
        if door.import_roots.folder(&self.dir).is_none() {
            return Err(Refusal::NotFound {
                field: "dir",
                message: "no importable directory there: it must exist below one of the import roots \
                          (service.import_roots)"
                    .into(),
            });
        }
        Ok(self)
    }

    async fn run(self, env: Arc<JobEnv>, lease: Lease, _job: Job) -> Outcome {
        run(&env, &lease, &self.dir).await
    }
}

/// Imports the folder `given` names below this process's import roots; messages name what
/// the request named, never where the server keeps it.
pub async fn run(env: &JobEnv, lease: &Lease, given: &str) -> Outcome {
    let resolved = env.import_roots.folder(given).ok_or_else(|| {
        format!(
            "{given}: no importable directory there: it must exist below one of the import roots (service.import_roots)"
        )
    })?;
    let shown = |m: String| m.replace(&resolved.display().to_string(), given);
    import_folder(env, lease, &resolved).await.map_err(shown).map(|end| match end {
        JobEnd::Done(message, mut result) => {
            // The report's file names, as the request would name them.
            let text = shown(result.to_string());
            result = serde_json::from_str(&text).unwrap_or(result);
            JobEnd::Done(shown(message), result)
        }
        other => other,
    })
}

async fn import_folder(env: &JobEnv, lease: &Lease, dir: &Path) -> Outcome {
    // The tables themselves must resolve below the roots too (a symlink in an allowed
    // directory may point anywhere).
    for kind in [spmd::TableKind::FrontTargets, spmd::TableKind::Wsu, spmd::TableKind::Lane] {
        let path = spmd::table::find_table(dir, kind).map_err(|e| e.to_string())?;
        if env.import_roots.below(&path).is_none() {
            return Err(format!("{} resolves outside the import roots (service.import_roots)", kind.name()));
        }
    }
    let roots = env.import_roots.clone();
    let held = lease.clone();
    let handle = tokio::runtime::Handle::current();
    let (owned, data) = (dir.to_owned(), env.config.data.clone());
    let (found, report) = tokio::task::spawn_blocking(move || {
        let last = std::cell::Cell::new(Instant::now());
        let progress = |kind: spmd::TableKind, rows: u64, read: u64, total: u64| {
            if last.get().elapsed() < Duration::from_millis(500) {
                return;
            }
            last.set(Instant::now());
            // Three tables, a third of the progress each.
            let table = match kind {
                spmd::TableKind::FrontTargets => 0.0,
                spmd::TableKind::Wsu => 1.0,
                spmd::TableKind::Lane => 2.0,
            };
            let p = (table + read as f64 / total.max(1) as f64) / 3.0 * 0.95;
            let _ = handle.block_on(held.progress(p, &format!("reading {}: {rows} rows", kind.name())));
        };
        // Each table through the roots' opener: below a root, and none of the store's files.
        let open = |path: &Path| {
            let given = path.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
            let resolved = roots.below(path).ok_or_else(|| format!("{given} resolves outside the import roots"))?;
            roots.open(&resolved, &given).map_err(|e| e.to_string())
        };
        spmd::read_spmd_dir(&owned, &data, &open, &progress)
    })
    .await
    .map_err(|e| format!("the import panicked: {e}"))?
    .map_err(|e| e.to_string())?;
    if lease.progress(0.95, "storing the events").await != Standing::Held {
        return Ok(JobEnd::Canceled("canceled after reading, before storing; the store is unchanged".into()));
    }
    let outcome =
        crate::app::store_import(&env.config, &env.store, "spmd", dir, &found, &report, serde_json::json!({}))
            .await
            .map_err(|e| e.to_string())?;
    let message = match &outcome {
        ImportOutcome::Imported { dataset_id, inserted, duplicates } => {
            format!("stored as dataset {dataset_id}: {inserted} events inserted, {duplicates} already present")
        }
        ImportOutcome::AlreadyImported { dataset_id } => format!("imported before as dataset {dataset_id}; unchanged"),
    };
    Ok(JobEnd::Done(message, serde_json::json!({ "report": report, "outcome": outcome })))
}
