//! The checked inputs of every interface: one type per quantity (a relative state, a comfort
//! sample, an observation), each number finite and within documented bounds, checked in one
//! place. HTTP reads them from a JSON object only (an array in its place, an unknown or a
//! repeated key is an error) and answers 422 naming the field; the command line reads them
//! from CSV rows (columns by name, case-insensitively) and flags, and stops naming the file,
//! the line and the column.
//!
//! The bounds are wide (far beyond any grid or any road) and exist so that nothing answers a
//! number it could not compute: `da = 1e39` would otherwise be classified.

use std::fmt;

use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::nav::env::RawObservation;
use crate::reach::{Encounter, StateError};

/// A quantity's value outside what it may be.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct InputError {
    /// The field, with the caller's prefix (`states[3].dx`, `dx`).
    pub field: String,
    /// What is wrong, with the allowed range.
    pub message: String,
}

/// A quantity read field by field (from a JSON object, a CSV row or flags) and checked.
pub trait Quantity: Sized {
    /// Its fields (CSV columns), in order.
    const FIELDS: &'static [&'static str];
    /// Which of them may be absent (default 0).
    const OPTIONAL: &'static [&'static str] = &[];
    /// What checking gives.
    type Checked;
    /// The quantity of the fields' values in [`Quantity::FIELDS`]'s order (absent optional
    /// ones `None`).
    fn from_fields(values: &[Option<f64>]) -> Self;
    /// Checks the bounds; `at` prefixes the field in errors (`state`, `states[3]`, or empty).
    fn check(&self, at: &str) -> Result<Self::Checked, InputError>;
}

/// `at.field`, or `field` without a prefix.
fn field_name(at: &str, field: &str) -> String {
    if at.is_empty() { field.to_owned() } else { format!("{at}.{field}") }
}

/// Bounds of the longitudinal and lateral ranges [m].
pub const RANGE_BOUND: f64 = 1000.0;
/// Bound of range rates and speeds [m/s].
pub const SPEED_BOUND: f64 = 100.0;
/// Bound of accelerations [m/s^2].
pub const ACCEL_BOUND: f64 = 50.0;
/// Bound of the distance to the goal [m].
pub const GOAL_BOUND: f64 = 100_000.0;
/// Bound of the yaw angle [rad] (exclusive).
pub const YAW_BOUND: f64 = 1.6;

/// Checks a requested horizon [s] against value function `vf`, whose horizon `T` is the
/// fixed one or the one its solve converged at: absent is `T`; given, it must be finite and in
/// `(0, T]`, or, for a converged value, in `(0, up_to]` (the game's cap,
/// `configured::value_horizon`, at every door), where past `T` the answer is the converged
/// value itself (the one the filter, the reward and Table I use as the game's value at every
/// longer horizon; its convergence was checked where `|V| <= reachability.speed.band`,
/// docs/model.md section 2). The horizon to query, at most `T`.
pub fn check_horizon(
    horizon: Option<f64>,
    vf: &crate::reach::ValueFunction,
    up_to: f64,
    field: &str,
) -> Result<Option<f64>, InputError> {
    let Some(tau) = horizon else { return Ok(None) };
    let t = vf.horizon();
    let most = if vf.converged() == Some(true) { up_to.max(t) } else { t };
    if !(tau.is_finite() && tau > 0.0 && tau <= most + 1e-9) {
        let range = if most.is_finite() { format!("in (0, {most}] s") } else { "positive".to_owned() };
        return Err(InputError { field: field.into(), message: format!("must be {range}, got {tau}") });
    }
    Ok(Some(tau.min(t)))
}

/// Reads a JSON object whose values are numbers, by field name: only an object (no array),
/// no unknown and no repeated key, every field not in `optional` present.
fn object_of_numbers<'de, D: Deserializer<'de>, const N: usize>(
    d: D,
    what: &'static str,
    fields: &'static [&'static str; N],
    optional: [bool; N],
) -> Result<[Option<f64>; N], D::Error> {
    struct V<const N: usize> {
        what: &'static str,
        fields: &'static [&'static str; N],
        optional: [bool; N],
    }
    impl<'de, const N: usize> Visitor<'de> for V<N> {
        type Value = [Option<f64>; N];
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "{} as an object with fields {}", self.what, self.fields.join(", "))
        }
        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
            let mut out = [None; N];
            while let Some(key) = map.next_key::<String>()? {
                let Some(i) = self.fields.iter().position(|f| *f == key) else {
                    return Err(de::Error::unknown_field(&key, self.fields));
                };
                if out[i].is_some() {
                    return Err(de::Error::custom(format_args!("duplicate field `{key}`")));
                }
                out[i] = Some(map.next_value::<f64>()?);
            }
            for (i, f) in self.fields.iter().enumerate() {
                if out[i].is_none() && !self.optional[i] {
                    return Err(de::Error::missing_field(f));
                }
            }
            Ok(out)
        }
    }
    d.deserialize_map(V { what, fields, optional })
}

/// An optional non-negative integer that JSON may spell `203` or `203.0` (JSON Schema counts
/// both as integers).
pub fn optional_integer<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
    let Some(v) = Option::<serde_json::Number>::deserialize(d)? else { return Ok(None) };
    if let Some(u) = v.as_u64() {
        return Ok(Some(u));
    }
    match v.as_f64() {
        Some(f) if f >= 0.0 && f.fract() == 0.0 && f < 1.8e19 => Ok(Some(f as u64)),
        _ => Err(de::Error::custom(format_args!("invalid value: {v}, expected a non-negative integer"))),
    }
}

/// A number as people read it: `1e30` rather than thirty-one digits.
fn readable(v: f64) -> String {
    if v.is_finite() && v != 0.0 && !(1e-4..1e7).contains(&v.abs()) { format!("{v:e}") } else { v.to_string() }
}

/// `value` finite and in `[lo, hi]`, or an error naming `at.field`.
fn within(at: &str, field: &str, value: f64, lo: f64, hi: f64) -> Result<(), InputError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(InputError {
            field: field_name(at, field),
            message: format!("must be a finite number in [{lo}, {hi}], got {}", readable(value)),
        })
    }
}

/// Field `i` of the values `from_fields` is given (0 where it is absent).
fn field(v: &[Option<f64>], i: usize) -> f64 {
    v.get(i).copied().flatten().unwrap_or_default()
}

/// A state: the relative state and, for the game with the vehicle's speed (the default),
/// that speed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"dx": 10.0, "dv": -3.0, "dy": 1.5, "speed": 12.0}))]
pub struct RelativeState {
    /// Longitudinal range [m], cyclist ahead > 0.
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dx: f64,
    /// Range rate `v_c - v` [m/s], closing < 0.
    #[schema(minimum = -100.0, maximum = 100.0)]
    pub dv: f64,
    /// Lateral range [m], cyclist to the left > 0.
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dy: f64,
    /// The vehicle's speed `v` [m/s]: required by value functions of the game with speed
    /// (`speed-4d`, the default; within `[0, dynamics.vehicle.max_speed]`), ignored by the
    /// paper's (`paper-3d`).
    #[schema(minimum = 0.0, maximum = 100.0)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed: Option<f64>,
}

impl<'de> Deserialize<'de> for RelativeState {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = object_of_numbers(d, "a state", &STATE_FIELDS, [false, false, false, true])?;
        Ok(Self::from_fields(&v))
    }
}

const STATE_FIELDS: [&str; 4] = ["dx", "dv", "dy", "speed"];

impl RelativeState {
    /// The relative state alone.
    pub fn of([dx, dv, dy]: [f64; 3]) -> Self {
        Self { dx, dv, dy, speed: None }
    }
}

impl Quantity for RelativeState {
    const FIELDS: &'static [&'static str] = &STATE_FIELDS;
    const OPTIONAL: &'static [&'static str] = &["speed"];
    type Checked = Encounter;

    fn from_fields(v: &[Option<f64>]) -> Self {
        Self { dx: field(v, 0), dv: field(v, 1), dy: field(v, 2), speed: v.get(3).copied().flatten() }
    }

    fn check(&self, at: &str) -> Result<Encounter, InputError> {
        within(at, "dx", self.dx, -RANGE_BOUND, RANGE_BOUND)?;
        within(at, "dv", self.dv, -SPEED_BOUND, SPEED_BOUND)?;
        within(at, "dy", self.dy, -RANGE_BOUND, RANGE_BOUND)?;
        if let Some(speed) = self.speed {
            within(at, "speed", speed, 0.0, SPEED_BOUND)?;
        }
        Ok(Encounter { dx: self.dx, dv: self.dv, dy: self.dy, speed: self.speed, yaw: 0.0 })
    }
}

/// The error of a state a value function cannot value (the speed missing or beyond its
/// game's), naming `at.speed`, or `at` for a state that is not finite.
pub fn state_error(at: &str, e: StateError) -> InputError {
    let field = match e {
        StateError::NotFinite => at.to_owned(),
        StateError::MissingSpeed | StateError::SpeedOutOfRange { .. } => field_name(at, "speed"),
    };
    InputError { field, message: e.to_string() }
}

/// One state with the cyclist's acceleration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"dx": 12.0, "dv": -3.0, "dy": 1.5, "da": -0.2}))]
pub struct ComfortSample {
    /// Longitudinal range [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dx: f64,
    /// Range rate [m/s].
    #[schema(minimum = -100.0, maximum = 100.0)]
    pub dv: f64,
    /// Lateral range [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dy: f64,
    /// Cyclist longitudinal acceleration [m/s^2].
    #[schema(minimum = -50.0, maximum = 50.0)]
    pub da: f64,
}

impl<'de> Deserialize<'de> for ComfortSample {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = object_of_numbers(d, "a comfort sample", &SAMPLE_FIELDS, [false; 4])?;
        Ok(Self::from_fields(&v))
    }
}

const SAMPLE_FIELDS: [&str; 4] = ["dx", "dv", "dy", "da"];

impl Quantity for ComfortSample {
    const FIELDS: &'static [&'static str] = &SAMPLE_FIELDS;
    type Checked = [f32; 4];

    fn from_fields(v: &[Option<f64>]) -> Self {
        let v = |i: usize| field(v, i);
        Self { dx: v(0), dv: v(1), dy: v(2), da: v(3) }
    }

    fn check(&self, at: &str) -> Result<[f32; 4], InputError> {
        let [dx, dv, dy] = RelativeState::of([self.dx, self.dv, self.dy]).check(at)?.state();
        within(at, "da", self.da, -ACCEL_BOUND, ACCEL_BOUND)?;
        Ok([dx as f32, dv as f32, dy as f32, self.da as f32])
    }
}

/// What the policy sees, in physical units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}))]
pub struct Observation {
    /// Longitudinal range, cyclist ahead > 0 [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dx: f64,
    /// Longitudinal relative speed `v_c - v cos(yaw)`, closing < 0 [m/s].
    #[schema(minimum = -100.0, maximum = 100.0)]
    pub dv: f64,
    /// Lateral range, cyclist to the left > 0 [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dy: f64,
    /// The vehicle's speed [m/s].
    #[schema(minimum = 0.0, maximum = 100.0)]
    pub speed: f64,
    /// Distance from the vehicle to the left lane line (positive inside the lane) [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub lane_left: f64,
    /// Distance from the vehicle to the right lane line (positive inside the lane) [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub lane_right: f64,
    /// Distance along the road to the goal [m].
    #[schema(minimum = -100000.0, maximum = 100000.0)]
    pub goal_distance: f64,
    /// The vehicle's yaw angle to the road [rad] (default 0; strictly within +-1.6). Not a
    /// network input: the safety filter uses it to tell the cyclist's speed from `dv`.
    #[schema(minimum = -1.599, maximum = 1.599)]
    #[serde(default)]
    pub yaw: f64,
}

const OBSERVATION_FIELDS: [&str; 8] = ["dx", "dv", "dy", "speed", "lane_left", "lane_right", "goal_distance", "yaw"];

impl<'de> Deserialize<'de> for Observation {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut optional = [false; 8];
        optional[7] = true;
        let v = object_of_numbers(d, "an observation", &OBSERVATION_FIELDS, optional)?;
        Ok(Self::from_fields(&v))
    }
}

impl Quantity for Observation {
    const FIELDS: &'static [&'static str] = &OBSERVATION_FIELDS;
    const OPTIONAL: &'static [&'static str] = &["yaw"];
    type Checked = RawObservation;

    fn from_fields(v: &[Option<f64>]) -> Self {
        let v = |i: usize| field(v, i);
        Self {
            dx: v(0),
            dv: v(1),
            dy: v(2),
            speed: v(3),
            lane_left: v(4),
            lane_right: v(5),
            goal_distance: v(6),
            yaw: v(7),
        }
    }

    fn check(&self, at: &str) -> Result<RawObservation, InputError> {
        let [dx, dv, dy] = RelativeState::of([self.dx, self.dv, self.dy]).check(at)?.state();
        within(at, "speed", self.speed, 0.0, SPEED_BOUND)?;
        within(at, "lane_left", self.lane_left, -RANGE_BOUND, RANGE_BOUND)?;
        within(at, "lane_right", self.lane_right, -RANGE_BOUND, RANGE_BOUND)?;
        within(at, "goal_distance", self.goal_distance, -GOAL_BOUND, GOAL_BOUND)?;
        if !(self.yaw.is_finite() && self.yaw.abs() < YAW_BOUND) {
            return Err(InputError {
                field: field_name(at, "yaw"),
                message: format!("must be an angle in (-{YAW_BOUND}, {YAW_BOUND}) rad, got {}", readable(self.yaw)),
            });
        }
        Ok(RawObservation {
            dx,
            dv,
            dy,
            speed: self.speed,
            lane_left: self.lane_left,
            lane_right: self.lane_right,
            goal_distance: self.goal_distance,
            yaw: self.yaw,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_converged_value_answers_past_its_horizon_with_itself_and_a_finite_one_does_not() {
        use crate::reach::{Axis, Grid, Model, ValueFunction};
        let grid = Grid::new(vec![Axis::new(-2.0, 2.0, 5), Axis::new(-1.0, 1.0, 3), Axis::new(-1.0, 1.0, 3)]);
        use crate::reach::sets::{InputBox, Interval};
        let vehicle = InputBox { accel: Interval::new(-4.0, 2.0), lateral_velocity: Interval::new(-1.0, 1.0) };
        let model = Model::Paper { vehicle };
        let values = grid.map_states(|s| s[0] as f32);
        let times = values.mapv(|_| f32::NAN);
        let finite = ValueFunction::new(grid.clone(), model, values.clone(), 1.0, 3.0);
        let converged = ValueFunction::new(grid, model, values, 1.0, 3.0).with_time_to_unsafe(times, Some(true));
        // Within its own horizon both answer at the horizon asked; absent is `T`.
        for vf in [&finite, &converged] {
            assert_eq!(check_horizon(Some(1.5), vf, 10.0, "horizon").unwrap(), Some(1.5));
            assert_eq!(check_horizon(None, vf, 10.0, "horizon").unwrap(), None);
            assert!(check_horizon(Some(0.0), vf, 10.0, "horizon").is_err());
            assert!(check_horizon(Some(f64::NAN), vf, 10.0, "horizon").is_err());
        }
        // Past it, the converged one answers with itself up to the set's horizon; the other
        // is refused, naming its own range.
        assert_eq!(check_horizon(Some(8.0), &converged, 10.0, "horizon").unwrap(), Some(3.0));
        assert!(check_horizon(Some(10.5), &converged, 10.0, "horizon").unwrap_err().message.contains("(0, 10] s"));
        assert_eq!(check_horizon(Some(1e6), &converged, f64::INFINITY, "h").unwrap(), Some(3.0));
        let e = check_horizon(Some(3.5), &finite, 10.0, "horizon").unwrap_err();
        assert!(e.message.contains("(0, 3] s") && e.field == "horizon", "{e:?}");
    }

    #[test]
    fn only_objects_with_the_known_fields_each_once() {
        let ok: RelativeState = serde_json::from_str(r#"{"dx": 1, "dv": -2.5, "dy": 0}"#).unwrap();
        assert_eq!(ok, RelativeState { dx: 1.0, dv: -2.5, dy: 0.0, speed: None });
        let with: RelativeState = serde_json::from_str(r#"{"dx": 1, "dv": -2.5, "dy": 0, "speed": 12}"#).unwrap();
        assert_eq!(with.check("state").unwrap().speed, Some(12.0));
        assert_eq!(RelativeState { speed: Some(-1.0), ..with }.check("state").unwrap_err().field, "state.speed");
        for (bad, says) in [
            ("[10, -3, 1.5]", "object"),
            (r#"{"dx": 1, "dv": 2}"#, "missing field `dy`"),
            (r#"{"dx": 1, "dv": 2, "dy": 3, "dz": 4}"#, "unknown field `dz`"),
            (r#"{"dx": 1, "dx": 1, "dv": 2, "dy": 3}"#, "duplicate field `dx`"),
            (r#"{"dx": "1", "dv": 2, "dy": 3}"#, "invalid type"),
        ] {
            let err = serde_json::from_str::<RelativeState>(bad).unwrap_err().to_string();
            assert!(err.contains(says), "{bad}: {err}");
        }
        let o: Observation = serde_json::from_str(
            r#"{"dx": 1, "dv": 2, "dy": 3, "speed": 4, "lane_left": 5, "lane_right": 6, "goal_distance": 7}"#,
        )
        .unwrap();
        assert_eq!(o.yaw, 0.0, "yaw is optional");
    }

    #[test]
    fn bounds_name_the_field() {
        let s = ComfortSample { dx: 1.0, dv: -5.0, dy: 0.2, da: 1e39 };
        let err = s.check("samples[0]").unwrap_err();
        assert_eq!(err.field, "samples[0].da");
        assert!(err.message.contains("[-50, 50]"), "{err}");
        assert_eq!(s.check("").unwrap_err().field, "da", "no prefix: the column's name");
        assert!(RelativeState::of([1e300, 0.0, 0.0]).check("state").is_err());
        assert!(RelativeState::of([1000.0, -100.0, -1000.0]).check("state").is_ok());
        let mut o = Observation {
            dx: 1.0,
            dv: 0.0,
            dy: 0.0,
            speed: 10.0,
            lane_left: 1.0,
            lane_right: 1.0,
            goal_distance: 50.0,
            yaw: 0.0,
        };
        assert!(o.check("observation").is_ok());
        o.speed = -1.0;
        assert_eq!(o.check("observation").unwrap_err().field, "observation.speed");
        o.speed = 1.0;
        o.yaw = 1.6;
        assert_eq!(o.check("observations[2]").unwrap_err().field, "observations[2].yaw");
    }
}
