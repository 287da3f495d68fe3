//! `cyclesafe value`: query a value function at one state.

use anyhow::Result;
use clap::Args;
use serde_json::json;

use crate::app::LoadedValue;
use crate::config::Config;
use crate::reach::ValueFunctionName;

/// Options of `cyclesafe value`.
#[derive(Debug, Args)]
pub struct ValueArgs {
    /// Longitudinal range dx [m] (cyclist ahead > 0).
    #[arg(long, allow_negative_numbers = true)]
    pub dx: f64,
    /// Range rate dv [m/s] (closing < 0).
    #[arg(long, allow_negative_numbers = true)]
    pub dv: f64,
    /// Lateral range dy [m] (cyclist to the left > 0).
    #[arg(long, allow_negative_numbers = true)]
    pub dy: f64,
    /// Which value function: nominal or comfort.
    #[arg(long, default_value = "nominal")]
    pub function: ValueFunctionName,
}

/// Runs `cyclesafe value`.
pub fn run(config: &Config, args: &ValueArgs) -> Result<()> {
    let name = args.function;
    let vf = LoadedValue::load(config, name)?.value;
    let vehicle = config.dynamics.vehicle;
    let state = [args.dx, args.dv, args.dy];
    let q = vf
        .query(state, &vehicle)
        .ok_or_else(|| anyhow::anyhow!("the state ({}, {}, {}) is not finite", args.dx, args.dv, args.dy))?;
    let out = json!({
        "function": name.as_str(),
        "state": { "dx": args.dx, "dv": args.dv, "dy": args.dy },
        "inside": q.inside(),
        "rule": q.rule,
        "value": q.value,
        "unsafe": q.unsafe_,
        "gradient": { "dx": q.gradient[0], "dv": q.gradient[1], "dy": q.gradient[2] },
        "optimal_control": { "accel": q.optimal_control[0], "lateral_velocity": q.optimal_control[1] },
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
