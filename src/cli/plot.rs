//! `cyclesafe plot ...`: pictures from the artifacts.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::comfort::ComfortMapSource;
use crate::plot::value_slice::{Slice, figure_slices, render_value_slice, value_panels};

/// `_dy<dy>[_<dy>...][_v<v>[_<v>...]]`: the slices' distinct lateral ranges and speeds.
fn slice_name(slices: &[Slice]) -> String {
    let mut dys: Vec<String> = Vec::new();
    let mut speeds: Vec<String> = Vec::new();
    for s in slices {
        let dy = s.dy.to_string();
        if !dys.contains(&dy) {
            dys.push(dy);
        }
        if let Some(v) = s.speed.map(|v| v.to_string()).filter(|v| !speeds.contains(v)) {
            speeds.push(v);
        }
    }
    let speeds = if speeds.is_empty() { String::new() } else { format!("_v{}", speeds.join("_")) };
    format!("_dy{}{speeds}", dys.join("_"))
}

/// Plots.
#[derive(Debug, Subcommand)]
pub enum PlotCommand {
    /// V over (dx, dv) at one or more lateral ranges (and, in the game with speed, vehicle
    /// speeds) with the zero level set, one panel per value function and a row per slice (the
    /// paper's Figure 1).
    ValueSlice {
        /// Lateral ranges of the slices [m], comma-separated (default: the paper's 1.25 m to
        /// the right; in the paper's game also 0.5 m to the right, where both zero levels show).
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        dy: Option<Vec<f64>>,
        /// The vehicle's speeds of the slices [m/s], comma-separated, a row per lateral range
        /// and speed (the game with speed; default 5,10,15).
        #[arg(long, value_delimiter = ',')]
        speed: Option<Vec<f64>>,
        /// Output file (.png or .svg); default `<artifacts>/plots/value_slice_dy<dy>[_<dy>...][_v<v>...].png`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The time to unsafe over (dx, dv) at one lateral range (and, in the game with speed, one
    /// vehicle speed), one panel per value function, with contours every 0.5 s (white: safe
    /// for the whole horizon).
    TimeToUnsafe {
        /// Lateral range of the slice [m] (default: the cyclist 0.5 m to the right).
        #[arg(long, default_value_t = crate::plot::time_to_unsafe::DEFAULT_DY, allow_negative_numbers = true)]
        dy: f64,
        /// The vehicle's speed of the slice [m/s] (the game with speed).
        #[arg(long, default_value_t = crate::plot::time_to_unsafe::DEFAULT_SPEED)]
        speed: f64,
        /// Output file (.png or .svg); default `<artifacts>/plots/time_to_unsafe_dy<dy>[_v<v>].png`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// One evaluated event (the paper's Figure 2): the cyclist, the human driver, fisac19,
    /// ours and ours with the filter, from the newest evaluation run holding the event.
    Event {
        /// The event's id in the store (default: the newest run's event where the human
        /// driver spent most states in the unsafe set).
        id: Option<i64>,
        /// The evaluation run (default: the newest one holding the event).
        #[arg(long)]
        run: Option<i64>,
        /// Output file (.png or .svg); default `<artifacts>/plots/event_<id>.png`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Reconstruction-error distributions of safe and dangerous test states with the
    /// comfort model's threshold.
    ComfortErrors {
        /// Output file (.png or .svg); default `<artifacts>/plots/comfort_errors.png`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// Draws a picture with `draw` (which writes to the path it is given) to `out`, or to
/// `default` (whose folder, the project's own, is made) without one. The picture is drawn to
/// a temporary file first and then written by the command line's output rules
/// ([`super::output`]): a pipe or a device is written through, a link followed, a regular
/// file replaced whole, a missing folder an error.
fn draw_to(
    out: Option<&std::path::Path>,
    default: std::path::PathBuf,
    draw: impl FnOnce(&std::path::Path) -> Result<()>,
) -> Result<super::output::Written> {
    let path = match out {
        Some(p) => p.to_owned(),
        None => {
            if let Some(parent) = default.parent() {
                std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
            }
            default
        }
    };
    let extension = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    if !matches!(extension.as_str(), "png" | "svg") {
        anyhow::bail!("{}: the file name must end in .png or .svg", path.display());
    }
    let scratch = tempfile::tempdir().context("making a temporary folder")?;
    let drawn = scratch.path().join(format!("picture.{extension}"));
    draw(&drawn)?;
    super::output::copy_to_output(&drawn, &path)
}

/// Runs `cyclesafe plot ...`.
pub fn run(ctx: &crate::app::Context, cmd: &PlotCommand) -> Result<()> {
    let config = ctx.config();
    match cmd {
        PlotCommand::ValueSlice { dy, speed, out } => {
            let dir = config.artifacts_dir();
            let values = crate::app::ValueFunctions::load(config)?;
            let nominal = &values.nominal.value;
            let panels = value_panels(nominal, values.comfort.as_ref().map(|c| &c.value));
            let model = nominal.model();
            if speed.is_some() && model.max_speed().is_none() {
                eprintln!("note: the paper's game has no speed axis; --speed is ignored");
            }
            let slices = figure_slices(model, dy.as_deref(), speed.as_deref());
            let default = dir.join("plots").join(format!("value_slice{}.png", slice_name(&slices)));
            let written = draw_to(out.as_deref(), default, |p| render_value_slice(p, &slices, &panels))?;
            println!("wrote {written}");
            Ok(())
        }
        PlotCommand::TimeToUnsafe { dy, speed, out } => {
            let values = crate::app::ValueFunctions::load(config)?;
            let panels = crate::plot::time_to_unsafe::time_panels(
                &values.nominal.value,
                values.comfort.as_ref().map(|c| &c.value),
            );
            let speed = values.nominal.value.model().max_speed().map(|_| *speed);
            let slice = Slice { dy: *dy, speed };
            let name = slice_name(&[slice]);
            let default = config.artifacts_dir().join("plots").join(format!("time_to_unsafe{name}.png"));
            let written = draw_to(out.as_deref(), default, |p| {
                crate::plot::time_to_unsafe::render_time_to_unsafe(p, slice, &panels)
            })?;
            println!("wrote {written}");
            Ok(())
        }
        PlotCommand::Event { id, run, out } => {
            let (id, run) = match id {
                Some(id) => (*id, *run),
                None => most_unsafe_human_event(ctx, *run)?,
            };
            let default = config.artifacts_dir().join("plots").join(format!("event_{id}.png"));
            let mut run_id = 0;
            let written = draw_to(out.as_deref(), default, |p| {
                run_id = plot_event(ctx, id, run, p)?;
                Ok(())
            })?;
            println!("wrote {written} (event {id} of evaluation run {run_id})");
            Ok(())
        }
        PlotCommand::ComfortErrors { out } => {
            if config.comfort.map != ComfortMapSource::Learned {
                println!("no comfort model to plot: comfort.map is not \"learned\"");
                return Ok(());
            }
            let dir = config.artifacts_dir();
            let meta = crate::artifact::comfort_artifact::read_comfort_meta(dir)?;
            let default = dir.join("plots").join("comfort_errors.png");
            let written = draw_to(out.as_deref(), default, |p| {
                crate::plot::comfort_errors::render_comfort_errors(p, &meta.report.test_errors, meta.threshold)
            })?;
            println!("wrote {written}");
            Ok(())
        }
    }
}

/// The event of run `run` (default: the newest) where the human driver spent the most states
/// in the unsafe set, and the run.
fn most_unsafe_human_event(ctx: &crate::app::Context, run: Option<i64>) -> Result<(i64, Option<i64>)> {
    let config = ctx.config();
    use crate::store::evaluations;
    let store_url = &config.store.url;
    ctx.block_on(async {
        let store = ctx.store().await?;
        let run = match run {
            Some(r) => Some(r),
            None => evaluations::list_runs(store, 1, 0).await?.1.first().map(|r| r.id),
        };
        let rows = match run {
            Some(r) => crate::app::run_rows(store, r, None, false).await?,
            None => Vec::new(),
        };
        let human = rows.iter().filter(|r| r.policy == crate::eval::EvalPolicy::Human);
        let best = human.max_by_key(|r| (r.scores.first().map_or(0, |s| s.unsafe_steps), -r.event_id));
        let best =
            best.with_context(|| format!("no evaluation run in {}; run `cyclesafe evaluate` first", store_url))?;
        anyhow::Ok((best.event_id, run))
    })
}

/// Draws event `id` of run `run` (default: the newest holding it) to `path`; returns the run.
fn plot_event(ctx: &crate::app::Context, id: i64, run: Option<i64>, path: &std::path::Path) -> Result<i64> {
    let config = ctx.config();
    use crate::store::{evaluations, events};
    let store_url = &config.store.url;
    let (run_id, rows, event) = ctx.block_on(async {
        let store = ctx.store().await?;
        let event = events::get(store, id).await?;
        let run_id = match run {
            Some(r) => Some(r),
            None => evaluations::latest_run_with_event(store, id).await?,
        };
        let rows = match run_id {
            Some(r) => crate::app::run_rows(store, r, Some(id), true).await?,
            None => Vec::new(),
        };
        anyhow::Ok((run_id, rows, event))
    })?;
    let event = event.with_context(|| format!("no event {id} in {}", store_url))?;
    let Some(run_id) = run_id.filter(|_| !rows.is_empty()) else {
        anyhow::bail!(
            "event {id} is in no evaluation run{}; `cyclesafe evaluate` evaluates the test events (see `cyclesafe evaluate --export RUN` for their ids)",
            run.map(|r| format!(" {r}")).unwrap_or_default()
        );
    };
    let nav = crate::nav::NavSettings::from_config(config);
    let scenario =
        crate::nav::Scenario::from_event(&event.event, Some(id), &nav).context("the event has too few samples")?;
    // One run per learned policy: its best on the validation split, as the service picks.
    let rows = crate::plot::event::one_run_per_policy(rows, |p| {
        p.policy().and_then(|name| crate::app::best_seed(config, name))
    });
    let seeds: Vec<String> =
        rows.iter().filter_map(|r| Some(format!("{} seed {}", r.policy.as_str(), r.seed?))).collect();
    let picture = crate::plot::event::EventPicture {
        title: format!("Event {id} (evaluation run {run_id}; {})", seeds.join(", ")),
        road: scenario.road,
        goal_x: scenario.goal_x,
        rows: &rows,
        others: Vec::new(),
    };
    crate::plot::event::render_event(path, &picture)?;
    Ok(run_id)
}
