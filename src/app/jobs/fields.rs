//! How job requests read some fields: as the schema says, and no looser.

/// Fields that, when given, must say something: a `sweep` is a string (not `null`), and
/// `policies` name at least one (leave either out for none), so that the request is one of
/// the schema's two forms of an evaluation.
pub(super) mod present {
    use std::collections::BTreeMap;

    use serde::{Deserialize, Deserializer, de};

    pub(crate) fn string<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
        String::deserialize(d).map(Some)
    }

    pub(crate) fn policies<'de, D: Deserializer<'de>>(d: D) -> Result<BTreeMap<String, String>, D::Error> {
        let policies = BTreeMap::<String, String>::deserialize(d)?;
        if policies.is_empty() {
            return Err(de::Error::custom("`policies` names no policy: name at least one, or leave it out"));
        }
        Ok(policies)
    }
}

/// Seeds and budgets as JSON may spell them: `31` or `31.0` (JSON Schema counts both as
/// integers), at most `i64::MAX` (the schema's `int64`).
pub(super) mod whole {
    use serde::{Deserialize, Deserializer, de};

    fn of<E: de::Error>(n: &serde_json::Number) -> Result<u64, E> {
        let whole = n.as_u64().or_else(|| n.as_f64().filter(|f| *f >= 0.0 && f.fract() == 0.0).map(|f| f as u64));
        whole.filter(|&u| i64::try_from(u).is_ok()).ok_or_else(|| {
            de::Error::custom(format_args!("invalid value: {n}, expected an integer in [0, {}]", i64::MAX))
        })
    }

    pub(crate) fn one<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        of(&serde_json::Number::deserialize(d)?)
    }

    pub(crate) fn optional<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
        Option::<serde_json::Number>::deserialize(d)?.as_ref().map(of).transpose()
    }

    pub(crate) fn many<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u64>, D::Error> {
        Vec::<serde_json::Number>::deserialize(d)?.iter().map(of).collect()
    }
}
