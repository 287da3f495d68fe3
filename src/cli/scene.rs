//! `cyclesafe scene`: the value of a scene of several cyclists (docs/model.md section 5a), the
//! vehicle's speed once and each cyclist's relative state; or, with `--csv`, of every scene
//! of a CSV. The same checks and answers as `POST /v1/scenes/value`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use serde_json::json;

use crate::app::LoadedValue;
use crate::app::answers::answer;
use crate::app::inputs::{InputError, Quantity, RelativeState, check_horizon, state_error};
use crate::app::scenes::{CONFLICT_SCOPE, SceneValue, value_scene};
use crate::config::Config;
use crate::reach::{Encounter, TimeToUnsafe, ValueFunction, ValueFunctionName};

/// Options of `cyclesafe scene`.
#[derive(Debug, Args)]
pub struct SceneArgs {
    /// The vehicle's speed v [m/s]: needed by the game with speed (`speed-4d`, the default),
    /// ignored by the paper's.
    #[arg(long)]
    pub speed: Option<f64>,
    /// One cyclist's relative state `DX,DV,DY` [m, m/s, m] (`--cyclist=-3,-6,0.4` when it
    /// starts with a minus); once per cyclist, 1 to `service.max_scene_cyclists`, no two
    /// alike.
    #[arg(long = "cyclist", value_name = "DX,DV,DY", allow_hyphen_values = true, required_unless_present = "csv")]
    pub cyclists: Vec<String>,
    /// Instead of one scene: a CSV of cyclists with columns scene (an integer id; a scene's
    /// rows one after another), dx, dv, dy and, for the game with speed, speed (the same on
    /// every row of a scene), a file or `-` for standard input; writes one CSV row per
    /// scene.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["cyclists", "speed"])]
    pub csv: Option<PathBuf>,
    /// Which value function: nominal or comfort.
    #[arg(long, default_value = "nominal")]
    pub function: ValueFunctionName,
    /// The horizon of the values [s], in (0, T] (default T).
    #[arg(long, allow_negative_numbers = true)]
    pub horizon: Option<f64>,
    /// Also look for a conflict between the cyclists' escapes (one safety-filter decision
    /// over each scene, about a hundred times a value's cost).
    #[arg(long)]
    pub conflict: bool,
}

/// A cyclist of `--cyclist DX,DV,DY`.
fn parse_cyclist(i: usize, text: &str) -> Result<[f64; 3]> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let numbers: Option<Vec<f64>> = parts.iter().map(|p| p.parse().ok()).collect();
    match numbers.as_deref() {
        Some(&[dx, dv, dy]) => Ok([dx, dv, dy]),
        _ => bail!("--cyclist #{} `{text}`: give three numbers DX,DV,DY", i + 1),
    }
}

/// The checked states of a scene's cyclists at the vehicle's `speed`: 1 to `most`, no two
/// alike, each within the bounds every door checks; errors name `at` and the cyclist.
fn checked(cyclists: &[[f64; 3]], speed: Option<f64>, most: usize, at: &str) -> Result<Vec<Encounter>, InputError> {
    let n = cyclists.len();
    if n == 0 || n > most {
        let message = format!("give 1 to {most} cyclists (`service.max_scene_cyclists`), got {n}");
        return Err(InputError { field: format!("{at}cyclists"), message });
    }
    for (i, c) in cyclists.iter().enumerate() {
        if let Some(j) = cyclists[..i].iter().position(|d| d == c) {
            let message = format!("the same state as cyclist {}", j + 1);
            return Err(InputError { field: format!("{at}cyclist {}", i + 1), message });
        }
    }
    cyclists
        .iter()
        .enumerate()
        .map(|(i, &[dx, dv, dy])| RelativeState { dx, dv, dy, speed }.check(&format!("{at}cyclist {}", i + 1)))
        .collect()
}

/// The scene's value, an error naming the cyclist whose state cannot be valued.
fn valued(
    config: &Config,
    vf: &ValueFunction,
    states: &[Encounter],
    (horizon, conflict): (Option<f64>, bool),
    at: &str,
) -> Result<SceneValue> {
    value_scene(config, vf, states, horizon, conflict).map_err(|(i, e)| {
        let e = state_error(&format!("{at}cyclist {}", i + 1), e);
        anyhow!("{}: {}", e.field, e.message)
    })
}

/// Runs `cyclesafe scene`.
pub fn run(config: &Config, args: &SceneArgs) -> Result<()> {
    let vf = LoadedValue::load(config, args.function)?.value;
    let horizon = check_horizon(args.horizon, &vf, crate::app::value_horizon(config), "--horizon")?;
    if let Some(path) = &args.csv {
        return scenes_of_csv(config, &vf, (horizon, args.conflict), path);
    }
    let cyclists: Vec<[f64; 3]> =
        args.cyclists.iter().enumerate().map(|(i, c)| parse_cyclist(i, c)).collect::<Result<_>>()?;
    let most = config.service.max_scene_cyclists;
    let states = checked(&cyclists, args.speed, most, "").map_err(|e| {
        let field = if e.field.ends_with(".speed") { "--speed".to_owned() } else { e.field };
        anyhow!("{field}: {}", e.message)
    })?;
    let scene = valued(config, &vf, &states, (horizon, args.conflict), "")?;
    let results: Vec<serde_json::Value> = cyclists
        .iter()
        .zip(&scene.answers)
        .map(|(&[dx, dv, dy], t)| {
            let mut out = json!({ "state": { "dx": dx, "dv": dv, "dy": dy } });
            if let (Some(map), Ok(serde_json::Value::Object(fields))) =
                (out.as_object_mut(), serde_json::to_value(answer(vf.model(), *t)))
            {
                map.extend(fields);
            }
            out
        })
        .collect();
    let out = json!({
        "function": args.function.as_str(),
        "game": vf.model().game_name(),
        "speed": args.speed,
        "results": results,
        // Numbered from 1, as the cyclists are given.
        "critical": scene.critical + 1,
        "value": scene.value,
        "conflict": scene.conflict,
        "conflict_scope": CONFLICT_SCOPE,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// One row of a scenes CSV.
#[derive(Clone, Copy, Debug)]
struct SceneRow {
    scene: f64,
    state: RelativeState,
}

impl Quantity for SceneRow {
    const FIELDS: &'static [&'static str] = &["scene", "dx", "dv", "dy", "speed"];
    const OPTIONAL: &'static [&'static str] = &["speed"];
    type Checked = (u64, Encounter);

    fn from_fields(v: &[Option<f64>]) -> Self {
        let state = RelativeState::from_fields(&v[1..]);
        Self { scene: v[0].unwrap_or(f64::NAN), state }
    }

    fn check(&self, at: &str) -> Result<Self::Checked, InputError> {
        let id = self.scene;
        if !(id.is_finite() && id >= 0.0 && id.fract() == 0.0 && id < 9.007_199_254_740_992e15) {
            let field = if at.is_empty() { "scene".to_owned() } else { format!("{at}.scene") };
            return Err(InputError { field, message: format!("{id}: must be a non-negative integer below 2^53") });
        }
        Ok((id as u64, self.state.check(at)?))
    }
}

/// The scene being read: its id, the line of its first row, its cyclists.
type Pending = (u64, u64, Vec<Encounter>);

/// `cyclesafe scene --csv`: one row per scene (its rows one after another): the scene, its
/// cyclists, the critical one (numbered from 1 within the scene), the scene's value, unsafe,
/// the time to unsafe (the soonest over its cyclists; empty: none within T) and the conflict
/// flag (empty unless `--conflict`, and without the speed).
fn scenes_of_csv(config: &Config, vf: &ValueFunction, asked: (Option<f64>, bool), path: &Path) -> Result<()> {
    let most = config.service.max_scene_cyclists;
    let mut out = csv::Writer::from_writer(std::io::stdout().lock());
    let mut seen = std::collections::HashSet::new();
    let mut pending: Option<Pending> = None;
    let mut started = false;
    let mut flush = |scene: Pending, out: &mut csv::Writer<_>| -> Result<()> {
        let (id, line, states) = scene;
        let at = format!("scene {id} (from line {line}): ");
        let relative: Vec<[f64; 3]> = states.iter().map(|e| [e.dx, e.dv, e.dy]).collect();
        let speed = states[0].speed;
        if states.iter().any(|e| e.speed != speed) {
            bail!("{at}the vehicle's speed differs between its rows (a scene has one vehicle)");
        }
        checked(&relative, speed, most, &at).map_err(|e| anyhow!("{}: {}", e.field, e.message))?;
        let scene = valued(config, vf, &states, asked, &at)?;
        let soonest =
            scene.answers.iter().filter_map(|t| t.time_to_unsafe.and_then(TimeToUnsafe::seconds)).reduce(f64::min);
        let optional = |v: Option<String>| v.unwrap_or_default();
        if !started {
            out.write_record(["scene", "cyclists", "critical", "value", "unsafe", "time_to_unsafe", "conflict"])?;
            started = true;
        }
        out.write_record([
            id.to_string(),
            states.len().to_string(),
            (scene.critical + 1).to_string(),
            scene.value.to_string(),
            (scene.value <= 0.0).to_string(),
            optional(soonest.map(|s| s.to_string())),
            optional(scene.conflict.map(|c| c.to_string())),
        ])?;
        Ok(())
    };
    super::batch::read_rows(path, |rows: &[(u64, SceneRow, (u64, Encounter))]| {
        for &(line, _, (id, state)) in rows {
            match pending.as_mut() {
                Some(p) if p.0 == id => p.2.push(state),
                _ => {
                    if !seen.insert(id) {
                        bail!("line {line}: scene {id} appears again after other scenes (a scene's rows come one after another)");
                    }
                    if let Some(done) = pending.replace((id, line, vec![state])) {
                        flush(done, &mut out)?;
                    }
                }
            }
        }
        Ok(out.flush()?)
    })
    .with_context(|| format!("reading scenes from {}", path.display()))?;
    if let Some(done) = pending.take() {
        flush(done, &mut out)?;
    }
    Ok(out.flush()?)
}
