//! Where artifacts live (the configuration's `[artifacts]` section).

use serde::{Deserialize, Serialize};

use crate::reach::{DynamicsConfig, ReachabilityConfig};
use crate::settings::SettingError;

/// Artifact locations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArtifactsConfig {
    /// Directory of artifacts, relative to the working directory unless absolute; with
    /// `url`, the local cache of the shared store.
    pub dir: String,
    /// Where artifacts are shared (`CYCLESAFE_ARTIFACTS_URL`): unset for `dir` alone,
    /// `s3://bucket/prefix` (endpoint and credentials from the `AWS_*` variables) or
    /// `file:///absolute/path`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
}

impl ArtifactsConfig {
    /// Checks every value against its allowed range; errors name the key within `[artifacts]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        if self.dir.trim().is_empty() {
            return Err(SettingError::new("dir", "\"\"", "must not be empty"));
        }
        if let Some(url) = &self.url
            && !url.trim().is_empty()
            && !(url.starts_with("s3://") || url.starts_with("file:///"))
        {
            return Err(SettingError::new(
                "url",
                format!("{url:?}"),
                "must be s3://bucket/prefix or file:///absolute/path",
            ));
        }

        Ok(())
    }
}

/// What the artifact files need of the configuration: all of it, to record in each sidecar
/// and compare on loading, and the parts they read. `config::Config` is one; the artifact
/// layer does not depend on how the configuration is assembled.
pub trait Configuration {
    /// The whole configuration as JSON: what a sidecar records, and what loading compares
    /// (each kind of artifact the keys its content depends on).
    fn recorded(&self) -> serde_json::Value;
    /// The game (its collision radius is the value functions').
    fn dynamics(&self) -> &DynamicsConfig;
    /// The solver's settings (a value function's sidecar records its scheme).
    fn reachability(&self) -> &ReachabilityConfig;
}
