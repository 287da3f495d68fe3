//! The store's settings (the configuration's `[store]` section).

use serde::{Deserialize, Serialize};

use super::StoreUrl;
use crate::settings::SettingError;

/// The store: SQLite (embedded) or PostgreSQL (shared).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    /// `sqlite://PATH` or `postgres://...` (`path`, the key of earlier versions, is read as
    /// this key while the layers merge: a plain path is an SQLite file).
    pub url: StoreUrl,
}

impl StoreConfig {
    /// Checks every value against its allowed range; errors name the key within `[store]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        // The URL was checked as it was read (`StoreUrl`'s parser names what is wrong).
        Ok(())
    }
}
