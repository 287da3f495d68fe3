//! Configuration: every number of the model, with `config/default.toml` as the defaults.
//!
//! A configuration is built in layers, each laid over the one before it:
//! the built-in defaults, a named profile (`default` or `quick`), an optional user file and
//! optional `key=value` overrides. The merged document is deserialised strictly (unknown keys
//! are errors that name their path) and then validated (out-of-range values are errors that
//! name the key and the allowed range).

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

pub use crate::data::{DataConfig, TransversalSign};
use crate::reach::ValueFunctionName;
pub use crate::reach::grid::Axis;
pub use crate::reach::sets::{InputBox, Interval, Region};
pub use crate::reach::solver::SpatialScheme;
pub use crate::reach::time::TimeScheme;
use crate::store::StoreUrl;

/// The built-in defaults (the single home of the model's numbers).
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");
/// The `quick` profile: a coarse grid and tiny budgets for tests and smoke runs.
pub const QUICK_TOML: &str = include_str!("../config/quick.toml");

/// Names of the built-in profiles, for error messages and `--help`.
pub const PROFILES: &[&str] = &["default", "quick"];

/// The whole configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The cyclist-vehicle game (docs/model.md section 1).
    pub dynamics: DynamicsConfig,
    /// The reachability solver (docs/model.md section 2).
    pub reachability: ReachabilityConfig,
    /// Where the cyclist is uncomfortable (docs/model.md section 3).
    pub comfort: ComfortConfig,
    /// Cyclist events (docs/model.md section 6).
    pub data: DataConfig,
    /// The SQLite store.
    pub store: StoreConfig,
    /// The synthetic generator.
    pub generator: GeneratorConfig,
    /// Navigation episodes (docs/model.md section 4).
    pub navigation: NavigationConfig,
    /// Deep Q-learning (docs/model.md section 4).
    pub dqn: DqnConfig,
    /// Evaluation (docs/model.md section 7).
    pub evaluation: EvaluationConfig,
    /// The HTTP service.
    pub service: ServiceConfig,
    /// Artifact locations.
    pub artifacts: ArtifactsConfig,
}

/// The HTTP service.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceConfig {
    /// Address to bind.
    pub bind: String,
    /// Largest request body [bytes].
    pub max_body_bytes: usize,
    /// Most states or samples per batch request.
    pub max_batch: usize,
    /// Request timeout [s].
    pub request_timeout: f64,
    /// Batch value queries and pictures computed at once (more wait in a queue).
    pub max_inflight_cpu: usize,
    /// The model queues and their batching.
    pub batching: BatchingConfig,
    /// Directories below which `import-spmd` jobs may read (after resolving symlinks);
    /// empty: the store's directory only.
    pub import_roots: Vec<String>,
    /// How long a claimed job's lease holds [s]; its replica renews it every third of that,
    /// and a job whose lease expired (its replica died) is claimed again by another.
    pub job_lease_s: f64,
    /// Origins (`https://dash.example.org`) whose browser pages may call the API (CORS);
    /// empty: none, and no CORS headers are sent.
    pub cors_origins: Vec<String>,
    /// Without a token, the host names (beyond the loopback ones) requests may address the
    /// server by (`Host`); `"*"`: any. Guards against DNS rebinding.
    pub allowed_hosts: Vec<String>,
    /// Connections served at once; more wait in the kernel's backlog.
    pub max_connections: usize,
    /// Time a client has to send a request's headers [s]; then the connection is closed.
    pub header_read_timeout: f64,
    /// Jobs of one kind that may wait in the queue; more get 429 with `Retry-After`.
    pub max_queued_jobs: usize,
}

/// The queue and batcher in front of each model (`service.batching`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchingConfig {
    /// Requests that may wait per model (and for the CPU beyond `max_inflight_cpu`); more get
    /// 429.
    pub queue: usize,
    /// Most rows per model call.
    pub max_rows: usize,
    /// How long a model's worker waits for more requests once it holds some [us].
    pub max_wait_us: u64,
}

/// Input bounds of the game and the collision disc.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Radius `r` of the collision disc [m].
    pub collision_radius: f64,
    /// The vehicle's control box.
    pub vehicle: InputBox,
    /// The comfortable cyclist's disturbance box.
    pub cyclist_nominal: InputBox,
    /// The startled cyclist's disturbance box.
    pub cyclist_startled: InputBox,
}

/// Solver settings and the grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReachabilityConfig {
    /// Horizon `T` of the avoid tube [s].
    pub horizon: f64,
    /// Spatial derivative scheme.
    pub spatial_scheme: SpatialScheme,
    /// Time integrator.
    pub time_scheme: TimeScheme,
    /// CFL number.
    pub cfl: f64,
    /// The solve keeps `V_tau` at every multiple of this horizon [s] (the tube behind the
    /// time to unsafe and the value at other horizons).
    pub tube_step: f64,
    /// The state grid.
    pub grid: GridConfig,
}

/// The 3-D state grid `(dx, dv, dy)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Longitudinal range axis [m].
    pub dx: Axis,
    /// Range-rate axis [m/s].
    pub dv: Axis,
    /// Lateral range axis [m].
    pub dy: Axis,
}

/// Source of the comfort map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ComfortMapSource {
    /// No comfort map: only the nominal value function.
    None,
    /// Explicit discomfort boxes from the configuration.
    Boxes,
    /// The learned comfort model.
    Learned,
}

/// The comfort map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComfortConfig {
    /// Where the map comes from.
    pub map: ComfortMapSource,
    /// Cyclist accelerations sampled per node for the learned map.
    pub da_samples: usize,
    /// The interaction zone: only here can the learned map startle the cyclist.
    pub zone: Region,
    /// Regions where the cyclist is uncomfortable (used when `map = "boxes"`).
    pub discomfort_boxes: Vec<Region>,
    /// The model's inputs, computed from `(dx, dv, dy, da)`.
    pub features: Vec<crate::comfort::Feature>,
    /// Train on the data and its mirror image in `dy`, and score a state as the mean of its
    /// and its mirror's errors, so that the map is symmetric.
    pub mirror: bool,
    /// How the outlier threshold is chosen on the validation split.
    pub threshold: ThresholdConfig,
    /// The autoencoder.
    pub autoencoder: AutoencoderConfig,
    /// Synthetic training states.
    pub augmentation: AugmentationConfig,
}

/// How the outlier threshold is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdConfig {
    /// The rule.
    pub rule: crate::comfort::ThresholdRule,
    /// For `rule = "false-positive-rate"`: the share of safe validation states called outliers.
    pub false_positive_rate: f64,
    /// Which validation states the rule sees.
    pub states: crate::comfort::ThresholdStates,
}

/// The comfort autoencoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutoencoderConfig {
    /// Encoder widths after the input; the decoder mirrors them.
    pub encoder: Vec<usize>,
    /// Passes over the training data.
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Networks trained from consecutive seeds; the best on the validation split is kept.
    pub restarts: usize,
    /// Seed of the first network.
    pub seed: u64,
}

/// Synthetic comfort-training states.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentationConfig {
    /// Synthetic states per observed closing state.
    pub copies: usize,
    /// Range of the factor on the time to collision.
    pub ttc_scale: Interval,
    /// Range of the synthetic cyclist acceleration [m/s^2].
    pub accel: Interval,
    /// Seed of the synthetic states (of the training split; the validation and test splits
    /// use the next two), apart from the networks' seeds so that every detector sees the
    /// same states.
    pub seed: u64,
}

/// The store: SQLite (embedded) or PostgreSQL (shared).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    /// `sqlite://PATH` or `postgres://...` (`path`, the key of earlier versions, is read as
    /// this key while the layers merge: a plain path is an SQLite file).
    pub url: StoreUrl,
}

/// The synthetic event generator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorConfig {
    /// Cyclist tracks to generate.
    pub events: usize,
    /// Seed.
    pub seed: u64,
}

/// Navigation episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavigationConfig {
    /// Simulation step [s].
    pub dt: f64,
    /// Time limit as a multiple of the human driver's duration.
    pub time_limit_factor: f64,
    /// Time added to the time limit [s].
    pub time_limit_extra: f64,
    /// Number of discrete accelerations (over `dynamics.vehicle.accel`).
    pub accel_levels: usize,
    /// Number of discrete yaw angles (over `[-max_yaw, max_yaw]`).
    pub yaw_levels: usize,
    /// Largest yaw angle [rad].
    pub max_yaw: f64,
    /// Largest AV speed [m/s].
    pub max_speed: f64,
    /// Road left of the left lane line usable for overtaking [m].
    pub overtaking_width: f64,
    /// Lane width when no lane line is usable [m].
    pub default_lane_width: f64,
    /// Reward weights.
    pub reward: RewardConfig,
    /// The HJ safety filter.
    pub filter: FilterConfig,
}

/// The reward of one step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Every step.
    pub time: f64,
    /// Per metre of distance to the goal gained.
    pub progress: f64,
    /// On reaching the goal.
    pub goal: f64,
    /// On a collision.
    pub collision: f64,
    /// On leaving the road.
    pub off_road: f64,
    /// `w_s`.
    pub safety_weight: f64,
    /// `c` [m].
    pub safety_clip: f64,
}

/// The HJ safety filter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterConfig {
    /// The policy's action stands while its predicted value (one step ahead, against the
    /// worst-case cyclist) exceeds this [m]; it covers one step of worst-case change of `V`.
    pub margin: f64,
}

/// The TD loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TdLoss {
    /// Mean squared error (the paper's).
    Mse,
    /// Huber (smooth L1, delta 1).
    Huber,
}

/// Deep Q-learning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DqnConfig {
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Discount per step.
    pub gamma: f64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Replay buffer capacity [transitions].
    pub replay_capacity: usize,
    /// Environment steps before the first update.
    pub learning_starts: usize,
    /// Environment steps per gradient update.
    pub train_every: usize,
    /// Gradient updates between target-network copies (with `target_tau = 0`).
    pub target_update: usize,
    /// Target-network averaging: after every update `target += tau (online - target)`;
    /// 0 copies the online network every `target_update` updates instead.
    pub target_tau: f64,
    /// Steps of the return before bootstrapping (`n`-step targets; 1 is plain DQN).
    pub n_step: usize,
    /// Exploration at the start.
    pub epsilon_start: f64,
    /// Exploration after the decay.
    pub epsilon_end: f64,
    /// Environment steps of the linear decay.
    pub epsilon_decay_steps: usize,
    /// TD loss.
    pub loss: TdLoss,
    /// Double DQN targets.
    pub double: bool,
    /// Budget of environment steps.
    pub max_steps: usize,
    /// Environment steps between validation evaluations.
    pub eval_every: usize,
    /// Validation events per evaluation.
    pub validation_events: usize,
    /// Evaluations without improvement that make a plateau.
    pub patience: usize,
    /// Improvement of the mean validation return that counts.
    pub plateau_tolerance: f64,
    /// Seed of weights, exploration, replay sampling and event order (of the first run).
    pub seed: u64,
    /// Training runs per policy, from seeds `seed, seed + 1, ...`.
    pub seeds: usize,
}

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationConfig {
    /// Number of held-out events.
    pub test_events: usize,
    /// The value function listed first and drawn along trajectories (every configured value
    /// function scores every row).
    pub scored_by: ValueFunctionName,
    /// The vehicle is alongside the cyclist while `dx` lies in this range [m] (the range is
    /// measured from the vehicle's front: from its rear to just ahead of it).
    pub alongside: Interval,
    /// Centre-to-centre lateral range minus edge-to-edge clearance: half the car's and half
    /// the bicycle's width [m].
    pub width_offset: f64,
    /// A pass closer than this clearance is a close pass (the common legal minimum) [m].
    pub close_pass: f64,
    /// Bootstrap resamples for the confidence intervals.
    pub bootstrap: usize,
    /// Seed of the resampling.
    pub seed: u64,
}

/// Artifact locations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArtifactsConfig {
    /// Directory of artifacts, relative to the working directory unless absolute.
    pub dir: String,
}

/// Why a configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The TOML text is malformed.
    #[error("{source_name}: {message}")]
    Syntax {
        /// Which layer (file name, profile, override).
        source_name: String,
        /// The parser's message.
        message: String,
    },
    /// A key is unknown or has the wrong type.
    #[error("{source_name}: key `{key}`: {message}")]
    Schema {
        /// Which layers were merged.
        source_name: String,
        /// Dotted path of the key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A value is out of its allowed range.
    #[error("key `{key}` = {value}: {message}")]
    Invalid {
        /// Dotted path of the key.
        key: String,
        /// The offending value as written.
        value: String,
        /// The rule it breaks.
        message: String,
    },
    /// The profile name is not one of [`PROFILES`].
    #[error("unknown profile `{0}`; known profiles: default, quick")]
    UnknownProfile(String),
    /// A `--set` override is not `key=value`.
    #[error("override `{0}` is not of the form key=value (for example reachability.cfl=0.5)")]
    BadOverride(String),
    /// The configuration file cannot be read.
    #[error("cannot read configuration file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

fn parse_layer(text: &str, source_name: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| ConfigError::Syntax {
        source_name: source_name.to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })
}

/// Lays `over` onto `base`: tables merge key by key, anything else is replaced. Keys of
/// earlier versions are read as their new names first (`store.path` is `store.url`).
fn merge(base: &mut toml::Table, mut over: toml::Table) {
    if let Some(toml::Value::Table(store)) = over.get_mut("store")
        && let Some(path) = store.remove("path")
    {
        store.entry("url").or_insert(path);
    }
    merge_tables(base, over);
}

fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Turns `a.b.c=value` into a nested table; the value is parsed as TOML, or taken as a
/// string when it is not valid TOML (so `comfort.map=boxes` works unquoted).
fn override_table(assignment: &str) -> Result<toml::Table, ConfigError> {
    let (key, raw) = assignment.split_once('=').ok_or_else(|| ConfigError::BadOverride(assignment.to_owned()))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(ConfigError::BadOverride(assignment.to_owned()));
    }
    let raw = raw.trim();
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_owned()));
    let mut table = toml::Table::new();
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap_or(key);
    let mut node = toml::Value::Table(toml::Table::from_iter([(last.to_owned(), value)]));
    while let Some(part) = parts.pop() {
        node = toml::Value::Table(toml::Table::from_iter([(part.to_owned(), node)]));
    }
    if let toml::Value::Table(t) = node {
        table = t;
    }
    Ok(table)
}

impl Config {
    /// The built-in defaults.
    pub fn defaults() -> Self {
        Self::from_layers(&[(DEFAULT_TOML, "config/default.toml")])
            .expect("the built-in defaults are valid (checked by a unit test)")
    }

    /// The built-in `quick` profile.
    pub fn quick() -> Self {
        Self::load(Some("quick"), None, &[]).expect("the quick profile is valid (checked by a unit test)")
    }

    /// Loads defaults, then `profile`, then the file at `path`, then `overrides`.
    pub fn load(profile: Option<&str>, path: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let file_text = match path {
            Some(p) => Some(
                std::fs::read_to_string(p)
                    .map_err(|source| ConfigError::Io { path: p.display().to_string(), source })?,
            ),
            None => None,
        };
        let mut layers: Vec<(String, String)> = Vec::new();
        match profile.unwrap_or("default") {
            "default" => {}
            "quick" => layers.push((QUICK_TOML.to_owned(), "profile `quick`".to_owned())),
            other => return Err(ConfigError::UnknownProfile(other.to_owned())),
        }
        if let (Some(text), Some(p)) = (file_text, path) {
            layers.push((text, p.display().to_string()));
        }
        let mut merged = parse_layer(DEFAULT_TOML, "config/default.toml")?;
        for (text, name) in &layers {
            merge(&mut merged, parse_layer(text, name)?);
        }
        for o in overrides {
            merge(&mut merged, override_table(o)?);
        }
        let mut names = vec!["defaults".to_owned()];
        names.extend(layers.iter().map(|(_, n)| n.clone()));
        if !overrides.is_empty() {
            names.push("overrides".to_owned());
        }
        Self::from_table(merged, &names.join(" + "))
    }

    /// This configuration with `overrides` (`key=value`, as `--set` takes them) applied.
    pub fn with_overrides(&self, overrides: &[&str]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = toml::from_str(&self.to_toml()).expect("a configuration's TOML parses");
        for o in overrides {
            merge(&mut table, override_table(o)?);
        }
        Self::from_table(table, "overrides")
    }

    fn from_layers(layers: &[(&str, &str)]) -> Result<Self, ConfigError> {
        let mut merged = toml::Table::new();
        for (text, name) in layers {
            merge(&mut merged, parse_layer(text, name)?);
        }
        Self::from_table(merged, "defaults")
    }

    fn from_table(table: toml::Table, source_name: &str) -> Result<Self, ConfigError> {
        let config: Config =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| ConfigError::Schema {
                source_name: source_name.to_owned(),
                key: e.path().to_string(),
                message: e.inner().to_string(),
            })?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a configuration always serialises")
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.dynamics.validate()?;
        self.reachability.validate()?;
        self.comfort.validate()?;
        self.data.validate()?;
        self.evaluation.validate()?;
        self.store.validate()?;
        self.generator.validate()?;
        self.navigation.validate()?;
        self.dqn.validate()?;
        self.service.validate()?;
        self.artifacts.validate()?;
        Ok(())
    }

    /// The artifact directory.
    pub fn artifacts_dir(&self) -> &Path {
        Path::new(&self.artifacts.dir)
    }
}

impl DynamicsConfig {
    /// Checks the `[dynamics]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let d = self;
        positive("dynamics.collision_radius", d.collision_radius)?;
        for (name, b) in [
            ("dynamics.vehicle", &d.vehicle),
            ("dynamics.cyclist_nominal", &d.cyclist_nominal),
            ("dynamics.cyclist_startled", &d.cyclist_startled),
        ] {
            ordered(&format!("{name}.accel"), b.accel)?;
            ordered(&format!("{name}.lateral_velocity"), b.lateral_velocity)?;
        }
        Ok(())
    }
}

impl ReachabilityConfig {
    /// Checks the `[reachability]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let r = self;
        positive("reachability.horizon", r.horizon)?;
        if !(r.cfl > 0.0 && r.cfl <= 1.0) {
            return Err(invalid("reachability.cfl", r.cfl, "must be in (0, 1]"));
        }
        if !(r.tube_step.is_finite() && r.tube_step > 0.0 && r.tube_step <= r.horizon) {
            return Err(invalid("reachability.tube_step", r.tube_step, "must be in (0, reachability.horizon] s"));
        }
        if r.horizon / r.tube_step > 1000.0 {
            return Err(invalid("reachability.tube_step", r.tube_step, "keeps more than 1000 horizons"));
        }
        for (name, axis) in [("dx", r.grid.dx), ("dv", r.grid.dv), ("dy", r.grid.dy)] {
            let key = format!("reachability.grid.{name}");
            if !(axis.min.is_finite() && axis.max.is_finite() && axis.min < axis.max) {
                return Err(invalid(
                    &key,
                    format!("{{ min = {}, max = {} }}", axis.min, axis.max),
                    "needs finite min < max",
                ));
            }
            if !(5..=2049).contains(&axis.nodes) {
                return Err(invalid(&format!("{key}.nodes"), axis.nodes, "must be in [5, 2049]"));
            }
        }
        let cells = r.grid.dx.nodes * r.grid.dv.nodes * r.grid.dy.nodes;
        if cells > 200_000_000 {
            return Err(invalid(
                "reachability.grid",
                cells,
                "has more than 200,000,000 nodes (about 0.8 GB per array)",
            ));
        }
        Ok(())
    }
}

impl ComfortConfig {
    /// Checks the `[comfort]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let c = self;
        if c.map == ComfortMapSource::Boxes && c.discomfort_boxes.is_empty() {
            return Err(invalid(
                "comfort.discomfort_boxes",
                "[]",
                "must hold at least one box when comfort.map = \"boxes\"",
            ));
        }
        if !(1..=64).contains(&c.da_samples) {
            return Err(invalid("comfort.da_samples", c.da_samples, "must be in [1, 64]"));
        }
        region_ordered("comfort.zone", &c.zone)?;
        let mut seen = std::collections::HashSet::new();
        if c.features.is_empty() || c.features.len() > 16 || !c.features.iter().all(|f| seen.insert(*f)) {
            return Err(invalid(
                "comfort.features",
                format!("{:?}", c.features.iter().map(|f| f.as_str()).collect::<Vec<_>>()),
                "needs 1 to 16 distinct features among dx, dv, dy, abs-dy, da, range, closing-rate",
            ));
        }
        let fpr = c.threshold.false_positive_rate;
        if !(fpr > 0.0 && fpr < 1.0) {
            return Err(invalid("comfort.threshold.false_positive_rate", fpr, "must be in (0, 1)"));
        }
        let ae = &c.autoencoder;
        if ae.encoder.is_empty() || ae.encoder.iter().any(|&w| !(1..=1024).contains(&w)) {
            return Err(invalid(
                "comfort.autoencoder.encoder",
                format!("{:?}", ae.encoder),
                "needs 1 to n widths in [1, 1024]",
            ));
        }
        if !(1..=100_000).contains(&ae.batch_size) {
            return Err(invalid("comfort.autoencoder.batch_size", ae.batch_size, "must be in [1, 100000]"));
        }
        if !(ae.learning_rate > 0.0 && ae.learning_rate < 1.0) {
            return Err(invalid("comfort.autoencoder.learning_rate", ae.learning_rate, "must be in (0, 1)"));
        }
        if !(1..=100).contains(&ae.restarts) {
            return Err(invalid("comfort.autoencoder.restarts", ae.restarts, "must be in [1, 100]"));
        }
        if ae.epochs > 100_000 {
            return Err(invalid("comfort.autoencoder.epochs", ae.epochs, "must be at most 100000"));
        }
        let aug = &c.augmentation;
        ordered("comfort.augmentation.ttc_scale", aug.ttc_scale)?;
        ordered("comfort.augmentation.accel", aug.accel)?;
        if !(aug.ttc_scale.lo > 0.0 && aug.ttc_scale.lo < aug.ttc_scale.hi) {
            return Err(invalid("comfort.augmentation.ttc_scale", aug.ttc_scale, "needs 0 < lo < hi"));
        }
        if aug.accel.lo >= aug.accel.hi {
            return Err(invalid("comfort.augmentation.accel", aug.accel, "needs lo < hi"));
        }
        for (i, b) in c.discomfort_boxes.iter().enumerate() {
            region_ordered(&format!("comfort.discomfort_boxes[{i}]"), b)?;
        }
        Ok(())
    }
}

impl DataConfig {
    /// Checks the `[data]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let data = self;
        positive("data.max_range", data.max_range)?;
        non_negative("data.min_duration", data.min_duration)?;
        positive("data.track_gap", data.track_gap)?;
        non_negative("data.right_side_margin", data.right_side_margin)?;
        positive("data.smoothing_window", data.smoothing_window)?;
        if data.usable_lane_quality > 3 {
            return Err(invalid("data.usable_lane_quality", data.usable_lane_quality, "must be in [0, 3]"));
        }
        if !(0.0..1.0).contains(&data.validation_fraction) {
            return Err(invalid("data.validation_fraction", data.validation_fraction, "must be in [0, 1)"));
        }
        if !(256..=1 << 30).contains(&data.max_line_bytes) {
            return Err(invalid("data.max_line_bytes", data.max_line_bytes, "must be in [256, 1073741824]"));
        }
        if !(16..=data.max_line_bytes).contains(&data.max_field_bytes) {
            return Err(invalid("data.max_field_bytes", data.max_field_bytes, "must be in [16, data.max_line_bytes]"));
        }
        Ok(())
    }
}

impl EvaluationConfig {
    /// Checks the `[evaluation]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let e = self;
        ordered("evaluation.alongside", e.alongside)?;
        non_negative("evaluation.width_offset", e.width_offset)?;
        positive("evaluation.close_pass", e.close_pass)?;
        if e.test_events == 0 {
            return Err(invalid("evaluation.test_events", 0, "must be at least 1"));
        }
        if !(10..=1_000_000).contains(&e.bootstrap) {
            return Err(invalid("evaluation.bootstrap", e.bootstrap, "must be in [10, 1000000]"));
        }
        Ok(())
    }
}

impl StoreConfig {
    /// Checks the `[store]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        // The URL was checked as it was read (`StoreUrl`'s parser names what is wrong).
        Ok(())
    }
}

impl GeneratorConfig {
    /// Checks the `[generator]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        if !(1..=10_000_000).contains(&self.events) {
            return Err(invalid("generator.events", self.events, "must be in [1, 10000000]"));
        }
        Ok(())
    }
}

impl NavigationConfig {
    /// Checks the `[navigation]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let n = self;
        positive("navigation.dt", n.dt)?;
        positive("navigation.time_limit_factor", n.time_limit_factor)?;
        non_negative("navigation.time_limit_extra", n.time_limit_extra)?;
        for (key, levels) in [("navigation.accel_levels", n.accel_levels), ("navigation.yaw_levels", n.yaw_levels)] {
            if !(1..=21).contains(&levels) {
                return Err(invalid(key, levels, "must be in [1, 21]"));
            }
        }
        if !(n.max_yaw.is_finite() && (0.0..1.5).contains(&n.max_yaw)) {
            return Err(invalid("navigation.max_yaw", n.max_yaw, "must be in [0, 1.5) rad"));
        }
        positive("navigation.max_speed", n.max_speed)?;
        non_negative("navigation.overtaking_width", n.overtaking_width)?;
        positive("navigation.default_lane_width", n.default_lane_width)?;
        let rw = &n.reward;
        for (key, v) in [
            ("navigation.reward.time", rw.time),
            ("navigation.reward.progress", rw.progress),
            ("navigation.reward.goal", rw.goal),
            ("navigation.reward.collision", rw.collision),
            ("navigation.reward.off_road", rw.off_road),
        ] {
            if !v.is_finite() {
                return Err(invalid(key, v, "must be a finite number"));
            }
        }
        non_negative("navigation.reward.safety_weight", rw.safety_weight)?;
        positive("navigation.reward.safety_clip", rw.safety_clip)?;
        non_negative("navigation.filter.margin", n.filter.margin)?;
        Ok(())
    }
}

impl DqnConfig {
    /// Checks the `[dqn]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let q = self;
        if !(q.learning_rate > 0.0 && q.learning_rate < 1.0) {
            return Err(invalid("dqn.learning_rate", q.learning_rate, "must be in (0, 1)"));
        }
        if q.hidden.is_empty() || q.hidden.iter().any(|&w| !(1..=4096).contains(&w)) {
            return Err(invalid("dqn.hidden", format!("{:?}", q.hidden), "needs 1 to n widths in [1, 4096]"));
        }
        if !(q.gamma > 0.0 && q.gamma < 1.0) {
            return Err(invalid("dqn.gamma", q.gamma, "must be in (0, 1)"));
        }
        if !(1..=65_536).contains(&q.batch_size) {
            return Err(invalid("dqn.batch_size", q.batch_size, "must be in [1, 65536]"));
        }
        if q.replay_capacity < q.batch_size || q.replay_capacity > 100_000_000 {
            return Err(invalid("dqn.replay_capacity", q.replay_capacity, "must be in [dqn.batch_size, 100000000]"));
        }
        for (key, v) in [
            ("dqn.train_every", q.train_every),
            ("dqn.target_update", q.target_update),
            ("dqn.eval_every", q.eval_every),
            ("dqn.validation_events", q.validation_events),
            ("dqn.patience", q.patience),
            ("dqn.max_steps", q.max_steps),
        ] {
            if v == 0 {
                return Err(invalid(key, v, "must be at least 1"));
            }
        }
        if !(0.0..=1.0).contains(&q.target_tau) {
            return Err(invalid("dqn.target_tau", q.target_tau, "must be in [0, 1]"));
        }
        if !(1..=64).contains(&q.n_step) {
            return Err(invalid("dqn.n_step", q.n_step, "must be in [1, 64]"));
        }
        if !(1..=64).contains(&q.seeds) {
            return Err(invalid("dqn.seeds", q.seeds, "must be in [1, 64]"));
        }
        for (key, v) in [("dqn.epsilon_start", q.epsilon_start), ("dqn.epsilon_end", q.epsilon_end)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(key, v, "must be in [0, 1]"));
            }
        }
        non_negative("dqn.plateau_tolerance", q.plateau_tolerance)?;
        Ok(())
    }
}

impl ServiceConfig {
    /// Checks the `[service]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let sv = self;
        if sv.bind.parse::<std::net::SocketAddr>().is_err() {
            return Err(invalid("service.bind", &sv.bind, "must be an address such as 127.0.0.1:8080"));
        }
        if !(1024..=1 << 30).contains(&sv.max_body_bytes) {
            return Err(invalid("service.max_body_bytes", sv.max_body_bytes, "must be in [1024, 1073741824]"));
        }
        if !(1..=1_000_000).contains(&sv.max_batch) {
            return Err(invalid("service.max_batch", sv.max_batch, "must be in [1, 1000000]"));
        }
        positive("service.request_timeout", sv.request_timeout)?;
        if !(1..=4096).contains(&sv.max_inflight_cpu) {
            return Err(invalid("service.max_inflight_cpu", sv.max_inflight_cpu, "must be in [1, 4096]"));
        }
        let b = &sv.batching;
        if !(1..=1_000_000).contains(&b.queue) {
            return Err(invalid("service.batching.queue", b.queue, "must be in [1, 1000000]"));
        }
        if !(1..=1_000_000).contains(&b.max_rows) {
            return Err(invalid("service.batching.max_rows", b.max_rows, "must be in [1, 1000000]"));
        }
        if b.max_wait_us > 1_000_000 {
            return Err(invalid("service.batching.max_wait_us", b.max_wait_us, "must be in [0, 1000000]"));
        }
        for origin in &sv.cors_origins {
            // As a browser sends it: scheme, host and port, nothing else.
            let exact = url::Url::parse(origin)
                .is_ok_and(|u| matches!(u.scheme(), "http" | "https") && u.origin().ascii_serialization() == *origin);
            if !exact {
                return Err(invalid(
                    "service.cors_origins",
                    origin,
                    "each must be an origin such as https://dash.example.org (scheme, host, optional port; no path)",
                ));
            }
        }
        for host in &sv.allowed_hosts {
            let plain = host == "*"
                || (!host.is_empty()
                    && host.len() <= 253
                    && host.chars().all(|c| c.is_ascii_alphanumeric() || "-.:".contains(c)));
            if !plain {
                return Err(invalid(
                    "service.allowed_hosts",
                    host,
                    "each must be a host name or address without a port (cyclesafe.example.org, 10.0.0.5), or \"*\"",
                ));
            }
        }
        if !(1..=1_000_000).contains(&sv.max_connections) {
            return Err(invalid("service.max_connections", sv.max_connections, "must be in [1, 1000000]"));
        }
        if !(sv.header_read_timeout.is_finite() && (0.1..=3600.0).contains(&sv.header_read_timeout)) {
            return Err(invalid("service.header_read_timeout", sv.header_read_timeout, "must be in [0.1, 3600] s"));
        }
        if !(1..=1_000_000).contains(&sv.max_queued_jobs) {
            return Err(invalid("service.max_queued_jobs", sv.max_queued_jobs, "must be in [1, 1000000]"));
        }
        if !(0.3..=86_400.0).contains(&sv.job_lease_s) {
            return Err(invalid("service.job_lease_s", sv.job_lease_s, "must be in [0.3, 86400]"));
        }
        Ok(())
    }
}

impl ArtifactsConfig {
    /// Checks the `[artifacts]` section; errors name the key.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        if self.dir.trim().is_empty() {
            return Err(invalid("artifacts.dir", "\"\"", "must not be empty"));
        }

        Ok(())
    }
}

fn invalid(key: &str, value: impl fmt::Display, message: &str) -> ConfigError {
    ConfigError::Invalid { key: key.to_owned(), value: value.to_string(), message: message.to_owned() }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid(key, v, "must be a finite number > 0")) }
}

fn non_negative(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(invalid(key, v, "must be a finite number >= 0")) }
}

fn region_ordered(key: &str, r: &Region) -> Result<(), ConfigError> {
    for (axis, range) in crate::reach::sets::REGION_AXES.iter().zip(r.bounds) {
        if let Some(range) = range {
            ordered(&format!("{key}.{axis}"), range)?;
        }
    }
    Ok(())
}

fn ordered(key: &str, r: Interval) -> Result<(), ConfigError> {
    if r.lo.is_finite() && r.hi.is_finite() && r.lo <= r.hi {
        Ok(())
    } else {
        Err(invalid(key, r, "must be [lo, hi] with finite lo <= hi"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_numbers_of_model_md() {
        let c = Config::defaults();
        assert_eq!(c.dynamics.vehicle.accel, Interval { lo: -4.0, hi: 2.0 });
        assert_eq!(c.dynamics.cyclist_startled.lateral_velocity, Interval { lo: -1.2, hi: 1.2 });
        assert_eq!(c.reachability.grid.dx.nodes, 121);
        assert_eq!(
            (c.reachability.grid.dv.min, c.reachability.grid.dv.max, c.reachability.grid.dv.nodes),
            (-20.0, 10.0, 121)
        );
        assert_eq!(c.reachability.grid.dy.nodes, 33);
        // The interaction zone |dx| <= 10 m, |dy| <= 2.5 m.
        let zone = c.comfort.zone;
        assert_eq!(zone.bounds, [Some(Interval { lo: -10.0, hi: 10.0 }), None, Some(Interval { lo: -2.5, hi: 2.5 })]);
        assert_eq!(c.reachability.cfl, 0.75);
        assert_eq!(c.reachability.horizon, 3.0);
        assert_eq!(c.evaluation.test_events, 60);
    }

    #[test]
    fn quick_profile_is_coarse_and_valid() {
        let q = Config::quick();
        assert!(q.reachability.grid.dx.nodes < Config::defaults().reachability.grid.dx.nodes);
        assert_eq!(q.dynamics, Config::defaults().dynamics);
    }

    #[test]
    fn printed_configuration_reads_back_identically() {
        let c = Config::quick();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, c.to_toml()).unwrap();
        assert_eq!(Config::load(None, Some(&path), &[]).unwrap(), c);
    }

    #[test]
    fn unknown_key_is_named() {
        let err = Config::load(None, None, &["reachability.grid.dz.nodes=3".into()]).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("reachability.grid") && msg.contains("dz"), "{msg}");
    }

    #[test]
    fn out_of_range_value_names_key_and_range() {
        let err = Config::load(None, None, &["reachability.cfl=1.5".into()]).unwrap_err();
        assert_eq!(err.to_string(), "key `reachability.cfl` = 1.5: must be in (0, 1]");
        let err = Config::load(None, None, &["dynamics.vehicle.accel=[2.0, -4.0]".into()]).unwrap_err();
        assert!(err.to_string().contains("dynamics.vehicle.accel"), "{err}");
    }

    #[test]
    fn wrong_type_names_key() {
        let err = Config::load(None, None, &["reachability.grid.dx.nodes=\"many\"".into()]).unwrap_err();
        assert!(err.to_string().contains("reachability.grid.dx.nodes"), "{err}");
    }

    #[test]
    fn unknown_enum_value_is_an_error() {
        let err = Config::load(None, None, &["reachability.spatial_scheme=weno7".into()]).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("reachability.spatial_scheme") && msg.contains("weno5"), "{msg}");
    }

    #[test]
    fn boxes_map_needs_boxes() {
        let err = Config::load(None, None, &["comfort.map=boxes".into()]).unwrap_err();
        assert!(err.to_string().contains("comfort.discomfort_boxes"), "{err}");
    }

    #[test]
    fn unknown_profile_and_malformed_override_are_errors() {
        assert!(matches!(Config::load(Some("fast"), None, &[]), Err(ConfigError::UnknownProfile(_))));
        assert!(matches!(Config::load(None, None, &["cfl".into()]), Err(ConfigError::BadOverride(_))));
    }

    #[test]
    fn malformed_file_is_a_syntax_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.toml");
        std::fs::write(&path, "[reachability\ncfl = 0.5").unwrap();
        let err = Config::load(None, Some(&path), &[]).unwrap_err();
        assert!(matches!(err, ConfigError::Syntax { .. }));
        assert!(err.to_string().contains("broken.toml"), "{err}");
    }
}
