//! Configuration: every number of the model, with `config/default.toml` as the defaults.
//!
//! A configuration is built in layers, each laid over the one before it:
//! the built-in defaults, a named profile (`default` or `quick`), an optional user file and
//! optional `key=value` overrides. The merged document is deserialised strictly (unknown keys
//! are errors that name their path) and then validated (out-of-range values are errors that
//! name the key and the allowed range). Each section is the settings type of the module that
//! reads it, which checks it (docs/architecture.md, "Settings"); this module only layers the
//! sources, assembles the sections and names the full key of an error.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::artifact::ArtifactsConfig;
use crate::comfort::ComfortConfig;
use crate::data::{DataConfig, GeneratorConfig};
use crate::eval::EvaluationConfig;
use crate::nav::{DqnConfig, NavigationConfig};
use crate::reach::{DynamicsConfig, ReachabilityConfig};
use crate::settings::SettingError;
use crate::settings::service::ServiceConfig;
use crate::store::StoreConfig;

/// The built-in defaults (the single home of the model's numbers).
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");
/// The `quick` profile: a coarse grid and tiny budgets for tests and smoke runs.
pub const QUICK_TOML: &str = include_str!("../config/quick.toml");
/// The `paper` profile: the paper's 3-D game to its fixed horizon.
pub const PAPER_TOML: &str = include_str!("../config/paper.toml");

/// Names of the built-in profiles, for error messages and `--help`.
pub const PROFILES: &[&str] = &["default", "quick", "paper"];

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
    #[error("unknown profile `{0}`; known profiles: default, quick, paper")]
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
    // The vehicle's yaw and speed bounds moved to [dynamics.vehicle], where the game reads
    // them too.
    let moved: Vec<(String, toml::Value)> = match over.get_mut("navigation") {
        Some(toml::Value::Table(n)) => {
            ["max_yaw", "max_speed"].iter().filter_map(|k| n.remove(*k).map(|v| ((*k).to_owned(), v))).collect()
        }
        _ => Vec::new(),
    };
    if !moved.is_empty() {
        let dynamics = over.entry("dynamics").or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(d) = dynamics {
            let vehicle = d.entry("vehicle").or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if let toml::Value::Table(v) = vehicle {
                for (k, value) in moved {
                    v.entry(k).or_insert(value);
                }
            }
        }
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
            "paper" => layers.push((PAPER_TOML.to_owned(), "profile `paper`".to_owned())),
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

    /// Checks every value against its allowed range: each section by its own module.
    pub fn validate(&self) -> Result<(), ConfigError> {
        type Check<'a> = &'a dyn Fn() -> Result<(), SettingError>;
        let sections: [(&str, Check<'_>); 12] = [
            ("dynamics", &|| self.dynamics.validate()),
            ("reachability", &|| self.reachability.validate()),
            ("reachability", &|| self.reachability.validate_with(&self.dynamics)),
            ("comfort", &|| self.comfort.validate()),
            ("data", &|| self.data.validate()),
            ("evaluation", &|| self.evaluation.validate()),
            ("store", &|| self.store.validate()),
            ("generator", &|| self.generator.validate()),
            ("navigation", &|| self.navigation.validate()),
            ("dqn", &|| self.dqn.validate()),
            ("service", &|| self.service.validate()),
            ("artifacts", &|| self.artifacts.validate()),
        ];
        for (name, check) in sections {
            crate::settings::section(name, check)?;
        }
        Ok(())
    }

    /// Every key of `sections` (`"dqn"`, ...) that `--set` takes a value for, with its
    /// default here and the rule its check enforces where a schema can state one (what the
    /// OpenAPI document says a sweep's configuration may set). Keys are the leaves of the
    /// configuration (`dqn.gamma`, `dynamics.vehicle.accel`), in the printed order.
    pub fn settable(&self, sections: &[&str]) -> Vec<(String, serde_json::Value, Option<crate::settings::Rule>)> {
        let rules = crate::settings::recorded_rules(|| {
            let _ = self.validate();
        });
        let mut out = Vec::new();
        let tree = serde_json::to_value(self).expect("a configuration always serialises");
        let mut stack: Vec<(String, &serde_json::Value)> =
            sections.iter().rev().filter_map(|&s| tree.get(s).map(|v| (s.to_owned(), v))).collect();
        while let Some((key, v)) = stack.pop() {
            match v {
                serde_json::Value::Object(o) if !o.is_empty() => {
                    stack.extend(o.iter().rev().map(|(k, v)| (format!("{key}.{k}"), v)));
                }
                // An axis a region leaves open (TOML has no null: it is not written at all).
                serde_json::Value::Null => {}
                _ => {
                    let rule = rules.iter().find(|(k, _)| *k == key).map(|(_, r)| r.clone());
                    out.push((key, v.clone(), rule));
                }
            }
        }
        out
    }

    /// The artifact directory.
    pub fn artifacts_dir(&self) -> &Path {
        Path::new(&self.artifacts.dir)
    }
}

impl crate::artifact::Configuration for Config {
    /// The store's URL with its password redacted: sidecars travel (to a shared bucket, to
    /// people), and no artifact depends on where the events are stored.
    fn recorded(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).expect("a configuration always serialises");
        v["store"]["url"] = self.store.url.to_string().into();
        v
    }

    fn dynamics(&self) -> &DynamicsConfig {
        &self.dynamics
    }

    fn reachability(&self) -> &ReachabilityConfig {
        &self.reachability
    }
}

impl From<SettingError> for ConfigError {
    fn from(e: SettingError) -> Self {
        Self::Invalid { key: e.key, value: e.value, message: e.message }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reach::sets::Interval;

    #[test]
    fn defaults_are_the_numbers_of_model_md() {
        let c = Config::defaults();
        assert_eq!(c.dynamics.vehicle.accel, Interval { lo: -4.0, hi: 2.0 });
        assert_eq!(c.dynamics.cyclist_startled.lateral_velocity, Interval { lo: -1.2, hi: 1.2 });
        let paper = &c.reachability.paper;
        assert_eq!(paper.grid.dx.nodes, 121);
        assert_eq!((paper.grid.dv.min, paper.grid.dv.max, paper.grid.dv.nodes), (-20.0, 10.0, 121));
        assert_eq!(paper.grid.dy.nodes, 33);
        assert_eq!(c.reachability.game, crate::reach::GameName::Speed4d);
        assert_eq!((c.reachability.speed.grid.v.max, c.reachability.speed.grid.vc.max), (30.0, 15.0));
        // The interaction zone |dx| <= 10 m, |dy| <= 2.5 m.
        let zone = c.comfort.zone;
        assert_eq!(zone.bounds, [Some(Interval { lo: -10.0, hi: 10.0 }), None, Some(Interval { lo: -2.5, hi: 2.5 })]);
        assert_eq!(c.reachability.cfl, 0.75);
        assert_eq!(paper.horizon, 3.0);
        let p = Config::load(Some("paper"), None, &[]).unwrap();
        assert_eq!((p.reachability.game, p.reachability.horizon()), (crate::reach::GameName::Paper3d, 3.0));
        assert_eq!(c.evaluation.test_events, 60);
    }

    #[test]
    fn quick_profile_is_coarse_and_valid() {
        let q = Config::quick();
        assert!(q.reachability.speed.grid.dx.nodes < Config::defaults().reachability.speed.grid.dx.nodes);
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
        let err = Config::load(None, None, &["reachability.speed.grid.dz.nodes=3".into()]).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("reachability.speed.grid") && msg.contains("dz"), "{msg}");
        // Keys of earlier versions read as their new names.
        let old = Config::load(None, None, &["navigation.max_yaw=0.2".into()]).unwrap();
        assert_eq!(old.dynamics.vehicle.max_yaw, 0.2);
        // The speed axes run from 0 to the configured speeds.
        let err = Config::load(None, None, &["dynamics.vehicle.max_speed=25.0".into()]).unwrap_err();
        assert!(err.to_string().contains("reachability.speed.grid.v"), "{err}");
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
        let err = Config::load(None, None, &["reachability.paper.grid.dx.nodes=\"many\"".into()]).unwrap_err();
        assert!(err.to_string().contains("reachability.paper.grid.dx.nodes"), "{err}");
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
