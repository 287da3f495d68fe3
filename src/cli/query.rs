//! `cyclesafe value`: query a value function at one state (or, with `--csv`, many).

use anyhow::Result;
use clap::Args;
use serde_json::json;

use crate::app::LoadedValue;
use crate::app::answers::answer;
use crate::app::inputs::{Quantity, RelativeState, check_horizon, state_error};
use crate::config::Config;
use crate::reach::ValueFunctionName;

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
    /// The vehicle's speed v [m/s]: needed by the game with speed (`speed-4d`, the default),
    /// ignored by the paper's.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Instead of one state: a CSV of states with columns dx, dv, dy and, for the game with
    /// speed, speed (a file, or `-` for standard input); writes one CSV row per state to
    /// standard output.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["dx", "dv", "dy", "speed"])]
    pub csv: Option<std::path::PathBuf>,
    /// Which value function: nominal or comfort.
    #[arg(long, default_value = "nominal")]
    pub function: ValueFunctionName,
    /// The horizon of the value, gradient and optimal control [s], in (0, T] (default T: the
    /// horizon the solve converged at, or the paper's game's fixed one); the time to unsafe
    /// is over the whole T either way.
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
    // The same checked state and answer as the API's.
    let given = RelativeState { dx, dv, dy, speed: args.speed };
    let flag = |field: &str| format!("--{}", field.rsplit('.').next().unwrap_or(field));
    let state = given.check("").map_err(|e| anyhow::anyhow!("{}: {}", flag(&e.field), e.message))?;
    let vf = LoadedValue::load(config, name)?.value;
    let horizon = check_horizon(args.horizon, &vf, crate::app::value_horizon(config), "--horizon")?;
    let t = vf.query_timed(&state, horizon).map_err(|e| {
        let e = state_error("", e);
        anyhow::anyhow!("{}: {}", if e.field.is_empty() { "the state".to_owned() } else { flag(&e.field) }, e.message)
    })?;
    let answer = answer(vf.model(), t.expect("a horizon checked to lie in (0, T]"));
    let mut out = json!({ "function": name.as_str(), "game": vf.model().game_name(), "state": given });
    if let (Some(map), serde_json::Value::Object(fields)) = (out.as_object_mut(), serde_json::to_value(answer)?) {
        map.extend(fields);
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
