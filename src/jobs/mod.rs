//! Jobs (docs/architecture.md, "Jobs"): the queue as a runner sees it, whatever the kinds.
//! A job is a kind's name and its parameters (JSON), kept by the store (`store::jobs`, which
//! holds the rows and their states); the runner ([`runner`]) claims jobs of the kinds it is
//! given ([`KindInfo`]), holds them under a lease and hands each to its body. What the kinds
//! are, their requests, admission checks and bodies, is `app::jobs`'s registry: this module
//! knows none of them.

pub mod runner;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

pub use crate::store::jobs::{Claimant, Job, JobState, MAX_ATTEMPTS, Standing};

/// A named set of configuration overrides: the keys `--set` takes, with their values (a
/// sweep's configuration, which its children carry). Its artifacts have a folder of their
/// own, named by a hash of the overrides.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NamedConfiguration {
    /// Its name in the sweep (`default` for no overrides).
    #[schema(example = "lateral-2.0")]
    pub name: String,
    /// Configuration keys and values, as `--set KEY=VALUE` takes them.
    #[schema(value_type = Settings)]
    pub set: BTreeMap<String, serde_json::Value>,
}

impl NamedConfiguration {
    /// The overrides as `--set` arguments (`KEY=VALUE`, the value as TOML).
    pub fn overrides(&self) -> Vec<String> {
        self.set.iter().map(|(k, v)| format!("{k}={}", toml_literal(v))).collect()
    }

    /// Whether it changes nothing.
    pub fn is_default(&self) -> bool {
        self.set.is_empty()
    }
}

/// Configuration keys and values, as `--set KEY=VALUE` takes them (the schema of one
/// configuration of a sweep). The document a server serves lists the keys with their types
/// and ranges (`service::openapi::settings_schema`).
#[derive(ToSchema)]
#[schema(value_type = Object, example = json!({"dynamics.cyclist_startled.lateral_velocity": [-2.0, 2.0]}))]
pub struct Settings(pub BTreeMap<String, serde_json::Value>);

/// Users' policies of an evaluation: name -> ONNX file below an import root (the schema of
/// its `policies`; at least one when given).
#[derive(ToSchema)]
#[schema(example = json!({"mine": "policies/mine.onnx"}))]
pub struct PolicyFiles(pub BTreeMap<String, String>);

/// Named configurations of a sweep (the schema of its `configurations`).
#[derive(ToSchema)]
pub struct Configurations(pub BTreeMap<String, Settings>);

/// A JSON value as a TOML literal (what `--set` parses).
fn toml_literal(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Array(items) => {
            format!("[{}]", items.iter().map(toml_literal).collect::<Vec<_>>().join(", "))
        }
        serde_json::Value::Object(o) => format!(
            "{{ {} }}",
            o.iter().map(|(k, v)| format!("{k:?} = {}", toml_literal(v))).collect::<Vec<_>>().join(", ")
        ),
        // Numbers, booleans and strings are spelled alike (JSON strings are TOML basic strings).
        other => other.to_string(),
    }
}

/// One kind of job as the runner sees it (an entry of `app::jobs`'s registry).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KindInfo {
    /// Its name in the store, the API and metrics.
    pub name: &'static str,
    /// Whether it takes one of a runner's CPU slots (a coordinator, waiting on other jobs,
    /// takes none).
    pub uses_cpu: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_configuration_is_handed_on_as_set_arguments_that_parse_back() {
        let set = [
            ("dynamics.cyclist_startled.lateral_velocity".to_owned(), serde_json::json!([-2.0, 2.0])),
            ("comfort.map".to_owned(), serde_json::json!("learned")),
            ("dqn.max_steps".to_owned(), serde_json::json!(1000)),
        ];
        let named = NamedConfiguration { name: "wide".into(), set: set.into_iter().collect() };
        let overrides = named.overrides();
        assert_eq!(
            overrides,
            ["comfort.map=\"learned\"", "dqn.max_steps=1000", "dynamics.cyclist_startled.lateral_velocity=[-2.0, 2.0]"]
        );
        let refs: Vec<&str> = overrides.iter().map(String::as_str).collect();
        let config = crate::config::Config::defaults().with_overrides(&refs).unwrap();
        assert_eq!(config.dynamics.cyclist_startled.lateral_velocity, crate::reach::sets::Interval::from([-2.0, 2.0]));
        assert_eq!(config.dqn.max_steps, 1000);
        assert!(!named.is_default() && NamedConfiguration::default().is_default());
    }
}
