//! `cyclesafe data ...`: generate, import and describe cyclist events.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Subcommand;
use indicatif::{HumanBytes, ProgressBar, ProgressStyle};
use serde_json::json;

use crate::comfort::dataset::{DangerShare, danger_share};
use crate::config::Config;
use crate::data::scene::SceneKind;
use crate::data::spmd::{self, ImportReport, TableKind};
use crate::data::{GeneratorConfig, synthetic};
use crate::reach::ValueFunction;
use crate::reach::ValueFunctionName;
use crate::store::events::{self, ImportOutcome};
use crate::store::{Store, stats};

/// Event data.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Import the SPMD tables DataFrontTargets, DataWsu and DataLane (.csv, .csv.gz or
    /// .csv.zip) found in DIR into the store.
    ImportSpmd {
        /// Directory holding the three tables.
        dir: PathBuf,
    },
    /// Write synthetic encounters as the three SPMD tables.
    Generate {
        /// Encounters to generate (default: generator.events).
        #[arg(long)]
        events: Option<usize>,
        /// Seed (default: generator.seed).
        #[arg(long)]
        seed: Option<u64>,
        /// Share of the pass and hold-back encounters that are scenes of several cyclists,
        /// in [0, 1] (default: generator.scene_share).
        #[arg(long)]
        scene_share: Option<f64>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Events per split, filter counts and distributions.
    Stats {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Generate and import the default synthetic dataset if the store holds no events.
    Ensure,
}

/// Runs `cyclesafe data ...`.
pub fn run(ctx: &crate::app::Context, cmd: &DataCommand) -> Result<()> {
    let config = ctx.config();
    match cmd {
        DataCommand::Generate { events, seed, scene_share, out } => {
            let generator = GeneratorConfig {
                events: events.unwrap_or(config.generator.events),
                seed: seed.unwrap_or(config.generator.seed),
                scene_share: scene_share.unwrap_or(config.generator.scene_share),
            };
            generator.validate().map_err(|e| e.within("generator"))?;
            generate(out, &generator)
        }
        DataCommand::ImportSpmd { dir } => ctx.block_on(async {
            import(config, ctx.store().await?, dir, "spmd", json!({})).await?;
            Ok(())
        }),
        DataCommand::Stats { json } => {
            let s = ctx.block_on(async { anyhow::Ok(stats::stats(ctx.store().await?).await?) })?;
            let (nominal, how) = nominal_value(config)?;
            let splits = ctx.splits()?;
            let observed = danger_share(splits.iter().flatten().map(|e| &e.event), &nominal);
            if *json {
                #[derive(serde::Serialize)]
                struct Out<'a> {
                    #[serde(flatten)]
                    store: &'a stats::StoreStats,
                    observed_states: DangerShare,
                }
                println!("{}", serde_json::to_string_pretty(&Out { store: &s, observed_states: observed })?);
            } else {
                print_stats(&s);
                println!(
                    "observed states: {}, {:.2} % dangerous (V_nominal <= 0, every state counted; {:.2} % off the grid, valued by extrapolation; {how})",
                    observed.states,
                    100.0 * observed.dangerous_fraction(),
                    100.0 * observed.off_grid_fraction()
                );
            }
            Ok(())
        }
        DataCommand::Ensure => ctx.block_on(async {
            let store = ctx.store().await?;
            let n = events::count(store).await?;
            if n > 0 {
                println!("store {}: {n} events, nothing to generate", config.store.url);
            } else {
                let generator = config.generator;
                let GeneratorConfig { events, seed, scene_share } = generator;
                let dir = config
                    .store
                    .url
                    .sqlite_path()
                    .and_then(Path::parent)
                    .filter(|p| !p.as_os_str().is_empty())
                    .unwrap_or(Path::new("data"))
                    .join(if scene_share > 0.0 {
                        format!("synthetic-{events}-seed{seed}-scenes{scene_share}")
                    } else {
                        format!("synthetic-{events}-seed{seed}")
                    });
                generate(&dir, &generator)?;
                let parameters = if scene_share > 0.0 {
                    json!({ "events": events, "seed": seed, "scene_share": scene_share })
                } else {
                    json!({ "events": events, "seed": seed })
                };
                import(config, store, &dir, "synthetic", parameters).await?;
            }
            Ok(())
        }),
    }
}

fn generate(out: &Path, generator: &GeneratorConfig) -> Result<()> {
    let GeneratorConfig { events, seed, .. } = *generator;
    let started = Instant::now();
    let bar = ProgressBar::new(events as u64);
    bar.set_style(
        ProgressStyle::with_template("generate [{bar:40.cyan/blue}] {pos}/{len} encounters {elapsed_precise}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let report = synthetic::generate(out, generator, |n| bar.set_position(n as u64))
        .with_context(|| format!("writing synthetic tables to {}", out.display()))?;
    bar.finish_and_clear();
    let [pass, hold, path, far, short] = report.scenarios;
    println!(
        "generated {events} encounters (seed {seed}) in {}: pass {pass}, hold back {hold}, bike path {path}, far {far}, short {short}",
        out.display()
    );
    if report.scenes[0] < events {
        let kinds: Vec<String> =
            SceneKind::ALL.iter().zip(report.scenes).map(|(k, n)| format!("{} {n}", k.as_str())).collect();
        println!("  scenes: {} ({} cyclist tracks)", kinds.join(", "), report.tracks);
    }
    println!(
        "  rows: DataFrontTargets {}, DataWsu {}, DataLane {} ({:.1} s)",
        report.rows[0],
        report.rows[1],
        report.rows[2],
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Reads `dir` and stores what it holds; prints the report.
async fn import(
    config: &Config,
    store: &Store,
    dir: &Path,
    source: &'static str,
    extra: serde_json::Value,
) -> Result<(ImportReport, ImportOutcome)> {
    let started = Instant::now();
    let bars: RefCell<Vec<(TableKind, ProgressBar)>> = RefCell::new(Vec::new());
    let progress = |kind: TableKind, rows: u64, read: u64, total: u64| {
        let mut bars = bars.borrow_mut();
        if bars.last().is_none_or(|(k, _)| *k != kind) {
            if let Some((_, b)) = bars.last() {
                b.finish();
            }
            let b = ProgressBar::new(total);
            b.set_style(
                ProgressStyle::with_template("{prefix:>16} [{bar:30.cyan/blue}] {bytes}/{total_bytes} {msg}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            b.set_prefix(kind.name());
            bars.push((kind, b));
        }
        let (_, b) = bars.last().expect("just pushed");
        b.set_position(read);
        let secs = b.elapsed().as_secs_f64().max(1e-3);
        b.set_message(format!("{rows} rows, {:.0} rows/s", rows as f64 / secs));
    };
    // The operator may name any folder; none of its files may be the store's own.
    let guard = crate::app::user_files::ImportRoots::store_only(config);
    let open = |path: &Path| guard.open_anywhere(path).map_err(|e| e.to_string());
    let (found, report) = spmd::read_spmd_dir(dir, &config.data, &open, &progress)
        .with_context(|| format!("importing {}", dir.display()))?;
    for (_, b) in bars.borrow().iter() {
        b.finish_and_clear();
    }
    let read_secs = started.elapsed().as_secs_f64();
    let outcome = crate::app::store_import(config, store, source, dir, &found, &report, extra).await?;
    print_report(dir, &report, &outcome, read_secs, started.elapsed().as_secs_f64());
    Ok((report, outcome))
}

fn print_report(dir: &Path, r: &ImportReport, outcome: &ImportOutcome, read_secs: f64, total_secs: f64) {
    let rows: u64 = r.rows.iter().sum();
    let bytes: u64 = r.files.iter().filter_map(|f| std::fs::metadata(f).ok()).map(|m| m.len()).sum();
    println!(
        "read {} in {read_secs:.2} s: DataFrontTargets {} rows, DataWsu {}, DataLane {} ({:.0} rows/s, {})",
        dir.display(),
        r.rows[0],
        r.rows[1],
        r.rows[2],
        rows as f64 / read_secs.max(1e-9),
        HumanBytes(bytes)
    );
    if r.malformed_rows > 0 {
        println!("  {} malformed rows skipped; the first ones:", r.malformed_rows);
        for (file, line, message) in &r.malformed_examples {
            println!("    {file}:{line}: {message}");
        }
    }
    println!(
        "  {} bicycle detections, {} cyclist events found: {} kept, dropped by max range {}, min duration {}, right side {}",
        r.bicycle_rows, r.events_found, r.events_kept, r.dropped[0], r.dropped[1], r.dropped[2]
    );
    if r.samples_without_host > 0 || r.tracks_without_host > 0 {
        println!(
            "  {} detections without a valid host row were left out ({} tracks had none at all)",
            r.samples_without_host, r.tracks_without_host
        );
    }
    match outcome {
        ImportOutcome::Imported { dataset_id, inserted, duplicates } => println!(
            "  stored as dataset {dataset_id}: {inserted} events inserted, {duplicates} already present ({total_secs:.2} s in all)"
        ),
        ImportOutcome::AlreadyImported { dataset_id } => {
            println!("  this data was imported before as dataset {dataset_id}; the store is unchanged")
        }
    }
}

/// The nominal value function: the artifact when it is up to date, else solved in memory
/// (a few seconds on the default grid); with a note saying which.
fn nominal_value(config: &Config) -> Result<(ValueFunction, &'static str)> {
    match crate::app::LoadedValue::load(config, ValueFunctionName::Nominal) {
        Ok(loaded) => Ok((loaded.value, "the nominal artifact")),
        Err(_) => {
            let problem = crate::app::reach_problem(config);
            let game = problem.nominal_game();
            let solution = problem.solve(&game, |_| std::ops::ControlFlow::Continue(()))?;
            Ok((problem.solved(&solution, &game), "nominal value function solved now: no up-to-date artifact"))
        }
    }
}

fn print_stats(s: &stats::StoreStats) {
    println!("datasets:");
    for d in &s.datasets {
        println!(
            "  {} {} {} ({}): {} rows of DataFrontTargets, {} malformed; {} events, {} kept, dropped max range {}, min duration {}, right side {}",
            d.id,
            d.source,
            d.path,
            d.created_at,
            d.rows_front_targets,
            d.malformed_rows,
            d.events_found,
            d.events_kept,
            d.dropped_max_range,
            d.dropped_min_duration,
            d.dropped_right_side
        );
    }
    let [train, validation, test] = s.per_split;
    let [kept, range, duration, right] = s.by_status;
    println!("events: {kept} kept (train {train}, validation {validation}, test {test})");
    println!("dropped: max range {range}, min duration {duration}, right side {right}");
    let scenes: i64 = s.scenes.per_kind.iter().map(|k| k.1).sum();
    if scenes > 0 {
        let kinds: Vec<String> = s
            .scenes
            .per_kind
            .iter()
            .map(|(k, n, kept)| {
                format!("{} {n} ({:.1} %, {kept} kept events)", k.as_str(), 100.0 * *n as f64 / scenes as f64)
            })
            .collect();
        println!("scenes: {scenes}: {}", kinds.join(", "));
    }
    if s.scenes.without_scene > 0 {
        println!(
            "  {} events were imported before scenes were recorded: each is a scene of its own (import the tables into a new store to group them)",
            s.scenes.without_scene
        );
    }
    println!("distributions over kept events:");
    println!(
        "  {:<28} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "", "n", "min", "p10", "median", "p90", "max", "mean"
    );
    for d in &s.distributions {
        let [a, b, c, e, f] = d.quantiles;
        println!(
            "  {:<28} {:>6} {a:>8.2} {b:>8.2} {c:>8.2} {e:>8.2} {f:>8.2} {:>8.2}",
            format!("{} [{}]", d.name, d.unit),
            d.n,
            d.mean
        );
    }
}
