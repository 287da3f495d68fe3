//! `cyclesafe value`: query a value function at one state (or, with `--csv`, many).

use anyhow::Result;
use clap::Args;
use serde_json::json;

use crate::app::LoadedValue;
use crate::app::inputs::{Quantity, RelativeState, check_horizon};
use crate::config::Config;
use crate::reach::{TimeToUnsafe, ValueFunctionName};

/// Options of `cyclesafe value`.
#[derive(Debug, Args)]
pub struct ValueArgs {
    /// Longitudinal range dx [m] (cyclist ahead > 0).
    #[arg(long, allow_negative_numbers = true, required_unless_present = "csv")]
    pub dx: Option<f64>,
    /// Range rate dv [m/s] (closing < 0).
    #[arg(long, allow_negative_numbers = true, required_unless_present = "csv")]
    pub dv: Option<f64>,
    /// Lateral range dy [m] (cyclist to the left > 0).
    #[arg(long, allow_negative_numbers = true, required_unless_present = "csv")]
    pub dy: Option<f64>,
    /// Instead of one state: a CSV of states with columns dx, dv, dy (a file, or `-` for
    /// standard input); writes one CSV row per state to standard output.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["dx", "dv", "dy"])]
    pub csv: Option<std::path::PathBuf>,
    /// Which value function: nominal or comfort.
    #[arg(long, default_value = "nominal")]
    pub function: ValueFunctionName,
    /// The horizon of the value, gradient and optimal control [s], in (0, T] (default T,
    /// `reachability.horizon`); the time to unsafe is over the whole T either way.
    #[arg(long, allow_negative_numbers = true)]
    pub horizon: Option<f64>,
}

/// Runs `cyclesafe value`.
pub fn run(config: &Config, args: &ValueArgs) -> Result<()> {
    let name = args.function;
    if let Some(path) = &args.csv {
        return super::batch::values(config, name, args.horizon, path);
    }
    let (Some(dx), Some(dv), Some(dy)) = (args.dx, args.dv, args.dy) else {
        anyhow::bail!("give --dx, --dv and --dy, or --csv FILE");
    };
    // The same checked state as the API's.
    let state = RelativeState { dx, dv, dy }.check("").map_err(|e| anyhow::anyhow!("--{}: {}", e.field, e.message))?;
    let vf = LoadedValue::load(config, name)?.value;
    let horizon = check_horizon(args.horizon, vf.horizon(), "--horizon")?;
    let vehicle = config.dynamics.vehicle;
    let t = vf
        .query_timed(state, horizon, &vehicle)
        .ok_or_else(|| anyhow::anyhow!("the state ({dx}, {dv}, {dy}) is not finite"))?;
    let q = t.query;
    let out = json!({
        "function": name.as_str(),
        "state": { "dx": dx, "dv": dv, "dy": dy },
        "inside": q.inside(),
        "rule": q.rule,
        "horizon": t.horizon,
        "value": q.value,
        "unsafe": q.unsafe_,
        "time_to_unsafe": t.time_to_unsafe.and_then(TimeToUnsafe::seconds),
        "gradient": { "dx": q.gradient[0], "dv": q.gradient[1], "dy": q.gradient[2] },
        "optimal_control": { "accel": q.optimal_control[0], "lateral_velocity": q.optimal_control[1] },
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
