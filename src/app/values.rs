//! The verified value functions of a configuration.

use anyhow::{Context, Result};

use crate::artifact::{self, ValueFunctionMeta};
use crate::comfort::ComfortMapSource;
use crate::config::Config;
use crate::reach::{ValueFunction, ValueFunctionName};

/// A loaded value function with its sidecar.
pub struct LoadedValue {
    /// The function.
    pub value: ValueFunction,
    /// Its sidecar.
    pub meta: ValueFunctionMeta,
}

/// The nominal value function, and the comfort-aware one when a comfort map is configured,
/// each checked against its sidecar, its hash and the configuration.
pub struct ValueFunctions {
    /// With the nominal disturbance.
    pub nominal: LoadedValue,
    /// With the comfort-aware disturbance (`None` when `comfort.map = "none"`).
    pub comfort: Option<LoadedValue>,
}

impl LoadedValue {
    /// Loads value function `name` of the configuration; a missing, corrupt or mismatched
    /// artifact is an error that says how to fix it.
    pub fn load(config: &Config, name: ValueFunctionName) -> Result<Self> {
        let (value, meta) = artifact::load_value_function(config.artifacts_dir(), name, config)
            .with_context(|| format!("loading the {name} value function"))?;
        Ok(Self { value, meta })
    }
}

impl ValueFunctions {
    /// Loads what the configuration calls for; a missing, corrupt or mismatched artifact is an
    /// error that says how to fix it.
    pub fn load(config: &Config) -> Result<Self> {
        let load = |name| LoadedValue::load(config, name);
        let nominal = load(ValueFunctionName::Nominal)?;
        let comfort =
            if config.comfort.map == ComfortMapSource::None { None } else { Some(load(ValueFunctionName::Comfort)?) };
        Ok(Self { nominal, comfort })
    }

    /// The value function of a name, or `None` when it is not configured.
    pub fn get(&self, name: ValueFunctionName) -> Option<&LoadedValue> {
        match name {
            ValueFunctionName::Nominal => Some(&self.nominal),
            ValueFunctionName::Comfort => self.comfort.as_ref(),
        }
    }

    /// Every loaded one, nominal first.
    pub fn iter(&self) -> impl Iterator<Item = &LoadedValue> {
        std::iter::once(&self.nominal).chain(self.comfort.as_ref())
    }
}
