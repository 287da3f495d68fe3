//! Batch queries from CSV: `cyclesafe value --csv`, `cyclesafe classify --csv` and
//! `cyclesafe recommend --csv` read one state, sample or observation per row (a header names
//! the columns, in any order and any case; other columns are ignored), from a file or `-`
//! (standard input), and write one output row per input row to standard output as they go.
//! Every row goes through the checked input types the API uses ([`crate::app::inputs`]): a
//! bad row stops the run with an error naming the file, the line, the column and the allowed
//! range (the rows of earlier chunks of 1024 are already written). An empty input, or a
//! header without the required columns, is an error too.

use std::io::{BufReader, Read};
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;

use crate::app::inputs::{ComfortSample, Observation, Quantity, RelativeState, check_horizon};
use crate::app::recommend::{decide, safety_filter};
use crate::app::{Artifacts, LoadedValue};
use crate::config::Config;
use crate::nav::env::RawObservation;
use crate::nav::{NavSettings, OBSERVATION, PolicyName, QFunction};
use crate::reach::{TimeToUnsafe, ValueFunctionName, ValueRule};

/// Rows are handed to the models this many at a time.
const CHUNK: usize = 1024;

/// The longest line read [bytes]: a longer one stops the read before it is buffered.
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// The most of a field or header an error message shows [characters].
const ECHO: usize = 200;

/// `text` without the double quotes around it, if it has them.
fn unquoted(text: &str) -> &str {
    text.strip_prefix('"').and_then(|t| t.strip_suffix('"')).unwrap_or(text)
}

/// At most [`ECHO`] characters of `text`, marked when cut.
fn echo(text: &str) -> String {
    let mut out: String = text.chars().take(ECHO).collect();
    if out.len() < text.len() {
        out.push_str("...");
    }
    out
}

/// A checked row: its line, the quantity as read and what checking it gave.
type Checked<Q> = (u64, Q, <Q as Quantity>::Checked);

/// Reads `path` (`-`: standard input) as CSV rows of the quantity `Q`, calling `each` with
/// chunks of checked rows. The header must name every column `Q` needs (in any case and
/// order); a field that is not a number, or out of its bounds, stops the read with an error
/// naming the file, the line, the column and what is allowed.
pub(super) fn read_rows<Q: Quantity>(path: &Path, mut each: impl FnMut(&[Checked<Q>]) -> Result<()>) -> Result<()> {
    let input: Box<dyn Read> = if path == Path::new("-") {
        Box::new(std::io::stdin().lock())
    } else {
        Box::new(std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?)
    };
    let name = if path == Path::new("-") { "standard input".to_owned() } else { path.display().to_string() };
    let bounded = crate::data::spmd::table::LineBounded::new(
        BufReader::new(input),
        MAX_LINE_BYTES,
        "1 MiB, the most a line may hold",
    );
    // No quoting: a quoted field could span lines past the line bound (numbers and column names
    // need no quotes; a field written in quotes has them removed below).
    let mut reader =
        csv::ReaderBuilder::new().trim(csv::Trim::All).quoting(false).has_headers(false).from_reader(bounded);
    let mut record = csv::StringRecord::new();
    let header_read = reader.read_record(&mut record).map_err(|e| anyhow!("{name} line 1: {e}"))?;
    if !header_read {
        bail!("{name} is empty: it needs a header naming the columns {}", Q::FIELDS.join(", "));
    }
    let header: Vec<String> =
        record.iter().map(|h| unquoted(h.trim_start_matches('\u{feff}').trim()).to_ascii_lowercase()).collect();
    if let Some(twice) = Q::FIELDS.iter().find(|f| header.iter().filter(|h| h == f).count() > 1) {
        bail!(
            "{name} line 1: the header names the column {twice} more than once (columns are matched case-insensitively)"
        );
    }
    let columns: Vec<Option<usize>> = Q::FIELDS.iter().map(|f| header.iter().position(|h| h == f)).collect();
    let missing: Vec<&str> = Q::FIELDS
        .iter()
        .zip(&columns)
        .filter(|(f, c)| c.is_none() && !Q::OPTIONAL.contains(f))
        .map(|(f, _)| *f)
        .collect();
    if !missing.is_empty() {
        bail!(
            "{name} line 1: the header lacks the column(s) {} (it has {}; columns are matched case-insensitively)",
            missing.join(", "),
            if header.iter().all(String::is_empty) { "none".to_owned() } else { echo(&header.join(", ")) }
        );
    }
    let mut chunk = Vec::with_capacity(CHUNK);
    let mut line = 1u64;
    loop {
        let more = reader.read_record(&mut record).map_err(|e| {
            let at = e.position().map_or(line + 1, |p| p.line());
            anyhow!("{name} line {at}: {e}")
        })?;
        if !more {
            break;
        }
        line = record.position().map_or(line + 1, |p| p.line());
        let mut values = Vec::with_capacity(columns.len());
        for (field, column) in Q::FIELDS.iter().zip(&columns) {
            let Some(c) = column else {
                values.push(None);
                continue;
            };
            let text = unquoted(record.get(*c).unwrap_or(""));
            let v: f64 = text
                .parse()
                .map_err(|_| anyhow!("{name} line {line} column {field}: `{}` is not a number", echo(text)))?;
            values.push(Some(v));
        }
        let quantity = Q::from_fields(&values);
        let checked =
            quantity.check("").map_err(|e| anyhow!("{name} line {line} column {}: {}", e.field, e.message))?;
        chunk.push((line, quantity, checked));
        if chunk.len() == CHUNK {
            each(&chunk)?;
            chunk.clear();
        }
    }
    if line == 1 {
        bail!("{name} holds a header and no row");
    }
    if !chunk.is_empty() {
        each(&chunk)?;
    }
    Ok(())
}

/// [`read_rows`] of `path`, writing `header` and then, chunk by chunk, the records `each`
/// makes of the rows, as CSV to standard output. Nothing is written before the first chunk
/// of rows is checked: an input that fails at its header or first rows writes no output.
fn transform<Q: Quantity>(
    path: &Path,
    header: &[&str],
    mut each: impl FnMut(&[Checked<Q>]) -> Result<Vec<Vec<String>>>,
) -> Result<()> {
    let mut out = csv::Writer::from_writer(std::io::stdout().lock());
    let mut started = false;
    read_rows(path, |rows| {
        let records = each(rows)?;
        if !started {
            out.write_record(header)?;
            started = true;
        }
        for record in records {
            out.write_record(&record)?;
        }
        // What is written is out as each chunk is done.
        Ok(out.flush()?)
    })?;
    Ok(out.flush()?)
}

/// `cyclesafe value --csv`: V at the horizon, unsafe, the time to unsafe (empty: safe for
/// the whole horizon), inside, the rule, the gradient over the game's axes and the optimal
/// safe control for each state. The game with speed needs a `speed` column.
pub fn values(config: &Config, name: ValueFunctionName, horizon: Option<f64>, path: &Path) -> Result<()> {
    let vf = LoadedValue::load(config, name)?.value;
    let horizon = check_horizon(horizon, &vf, crate::app::value_horizon(config), "--horizon")?;
    let model = *vf.model();
    let dim = model.dim();
    let gradient_columns: Vec<String> = model.axis_names().iter().map(|a| format!("grad_{a}")).collect();
    let mut header: Vec<&str> =
        vec!["dx", "dv", "dy", "speed", "horizon", "value", "unsafe", "time_to_unsafe", "inside", "rule"];
    header.extend(gradient_columns.iter().map(String::as_str));
    header.extend(["accel", "lateral_velocity", "yaw"]);
    let optional = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    transform(path, &header, |rows: &[Checked<RelativeState>]| {
        let mut out = Vec::new();
        for (line, r, state) in rows {
            let t = vf
                .query_timed(state, horizon)
                .map_err(|e| anyhow!("line {line}: {e}"))?
                .expect("a horizon checked to lie in (0, T]");
            let q = t.query;
            let rule = serde_json::to_value(q.rule)?.as_str().unwrap_or_default().to_owned();
            let mut record = vec![
                r.dx.to_string(),
                r.dv.to_string(),
                r.dy.to_string(),
                optional(r.speed),
                t.horizon.to_string(),
                q.value.to_string(),
                q.unsafe_.to_string(),
                optional(t.time_to_unsafe.and_then(TimeToUnsafe::seconds)),
                q.inside().to_string(),
                rule,
            ];
            record.extend(q.gradient[..dim].iter().map(f64::to_string));
            let c = q.optimal_control;
            record.extend([c.accel.to_string(), c.lateral_velocity.to_string(), optional(c.yaw)]);
            out.push(record);
        }
        Ok(out)
    })
}

/// Options of `cyclesafe classify`.
#[derive(Debug, Args)]
pub struct ClassifyArgs {
    /// CSV of samples with columns dx, dv, dy, da (a file, or `-` for standard input).
    #[arg(long, value_name = "FILE")]
    pub csv: std::path::PathBuf,
}

/// `cyclesafe classify --csv`: the comfort model's reconstruction error and label per sample.
pub fn classify(config: &Config, args: &ClassifyArgs) -> Result<()> {
    let (model, _) = crate::artifact::load_comfort_model(config.artifacts_dir(), config)
        .context("classifying needs the comfort model (comfort.map = \"learned\"; run `cyclesafe precompute`)")?;
    transform(&args.csv, &["dx", "dv", "dy", "da", "error", "label"], |rows: &[Checked<ComfortSample>]| {
        let mut out = Vec::new();
        let samples: Vec<[f32; 4]> = rows.iter().map(|(_, _, s)| *s).collect();
        let classified = model.classify(&samples).context("the comfort model")?;
        for ((_, r, _), c) in rows.iter().zip(classified) {
            let label = serde_json::to_value(c.label)?.as_str().unwrap_or_default().to_owned();
            out.push(vec![
                r.dx.to_string(),
                r.dv.to_string(),
                r.dy.to_string(),
                r.da.to_string(),
                c.error.to_string(),
                label,
            ]);
        }
        Ok(out)
    })
}

/// Options of `cyclesafe recommend`.
#[derive(Debug, Args)]
pub struct RecommendArgs {
    /// CSV of observations with columns dx, dv, dy, speed, lane_left, lane_right,
    /// goal_distance and optionally yaw (a file, or `-` for standard input).
    #[arg(long, value_name = "FILE")]
    pub csv: std::path::PathBuf,
    /// `fisac19` or `ours`.
    #[arg(long, default_value = "ours", value_parser = parse_policy)]
    pub policy: PolicyName,
    /// The training run (seed); default: the run with the best validation return.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Pass each action through the HJ safety filter.
    #[arg(long)]
    pub filter: bool,
}

fn parse_policy(s: &str) -> Result<PolicyName, String> {
    PolicyName::ALL.into_iter().find(|p| p.as_str() == s).ok_or_else(|| format!("`{s}`: expected fisac19 or ours"))
}

/// `cyclesafe recommend --csv`: the policy's action per observation (and the filter's).
pub fn recommend(config: &Config, args: &RecommendArgs) -> Result<()> {
    let artifacts = Artifacts::load(config, None)?;
    let runs = artifacts.policies.iter().filter(|p| p.meta.name == args.policy);
    let policy = match args.seed {
        Some(s) => runs.into_iter().find(|p| p.meta.seed == s),
        None => crate::artifact::policy_artifact::best_run(runs.clone().map(|p| &p.meta))
            .and_then(|best| artifacts.policies.iter().find(|p| std::ptr::eq(&p.meta, best))),
    }
    .with_context(|| {
        format!(
            "no {} policy run{}",
            args.policy.as_str(),
            args.seed.map(|s| format!(" with seed {s}")).unwrap_or_default()
        )
    })?;
    let nav = NavSettings::from_config(config);
    let value = artifacts.values.get(args.policy.value_function()).map(|v| &v.value);
    let filter = match (args.filter, value) {
        (true, Some(v)) => Some(safety_filter(config, &nav, v)?),
        (true, None) => bail!("no value function is loaded for the filter"),
        (false, _) => None,
    };
    transform(
        &args.csv,
        &[
            "dx",
            "dv",
            "dy",
            "speed",
            "action",
            "accel",
            "yaw",
            "lateral_velocity",
            "policy_action",
            "filtered",
            "predicted_value",
            "predicted_inside",
            "action_value",
            "backup_value",
            "seed",
        ],
        |rows: &[Checked<Observation>]| {
            let mut out = Vec::new();
            let observations: Vec<RawObservation> = rows.iter().map(|(_, _, o)| *o).collect();
            let x: Vec<[f32; OBSERVATION]> = observations.iter().map(RawObservation::normalised).collect();
            let x = ndarray::ArrayView2::from_shape((x.len(), OBSERVATION), x.as_flattened())?;
            let q = policy.q.q_values(x).context("the policy")?;
            let q: Vec<Vec<f32>> = q.rows().into_iter().map(|r| r.to_vec()).collect();
            for (o, d) in observations.iter().zip(decide(&nav, filter.as_ref(), &observations, &q)) {
                out.push(vec![
                    o.dx.to_string(),
                    o.dv.to_string(),
                    o.dy.to_string(),
                    o.speed.to_string(),
                    d.action.index.to_string(),
                    d.action.accel.to_string(),
                    d.action.yaw.to_string(),
                    d.lateral_velocity.to_string(),
                    d.policy_action.index.to_string(),
                    d.filtered.to_string(),
                    d.filter.map(|f| f.predicted_value.to_string()).unwrap_or_default(),
                    d.filter
                        .and_then(|f| f.predicted_rule)
                        .map(|r| (r == ValueRule::Interpolated).to_string())
                        .unwrap_or_default(),
                    d.filter.map(|f| f.action_value.to_string()).unwrap_or_default(),
                    d.filter.map(|f| f.backup_value.to_string()).unwrap_or_default(),
                    policy.meta.seed.to_string(),
                ]);
            }
            Ok(out)
        },
    )
}
