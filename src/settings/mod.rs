//! What every module's settings share (docs/architecture.md, "Settings"): each module defines
//! the settings it reads and checks them itself; a broken rule is a [`SettingError`] naming
//! the key within the module's section, and `config.rs` prefixes the section so that the
//! message names the full key (`key `dqn.gamma` = 1.5: must be in (0, 1)`).
//!
//! The shells' own settings live here too ([`service`], the `[service]` section, which the
//! server, the worker and the jobs read), so that `config.rs` assembles the sections without
//! importing a shell.

pub mod service;

use std::fmt;

/// A setting out of its allowed range.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("key `{key}` = {value}: {message}")]
pub struct SettingError {
    /// Dotted path of the key (within the section until [`SettingError::within`]).
    pub key: String,
    /// The offending value as written.
    pub value: String,
    /// The rule it breaks.
    pub message: String,
}

impl SettingError {
    /// The error of `key` holding `value`, which breaks `message`.
    pub fn new(key: &str, value: impl fmt::Display, message: &str) -> Self {
        Self { key: key.to_owned(), value: value.to_string(), message: message.to_owned() }
    }

    /// The same error, its key seen from the enclosing section (`dqn` + `gamma`).
    #[must_use]
    pub fn within(mut self, section: &str) -> Self {
        self.key = format!("{section}.{}", self.key);
        self
    }
}

/// `v` must be finite and positive.
pub fn positive(key: &str, v: f64) -> Result<(), SettingError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(SettingError::new(key, v, "must be a finite number > 0")) }
}

/// `v` must be finite and not negative.
pub fn non_negative(key: &str, v: f64) -> Result<(), SettingError> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(SettingError::new(key, v, "must be a finite number >= 0")) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_within_a_section_is_named_in_full() {
        let e = positive("gamma", -1.0).unwrap_err().within("dqn");
        assert_eq!(e.to_string(), "key `dqn.gamma` = -1: must be a finite number > 0");
        assert!(non_negative("x", 0.0).is_ok() && non_negative("x", f64::NAN).is_err());
    }
}
