//! What every module's settings share (docs/architecture.md, "Settings"): each module defines
//! the settings it reads and checks them itself; a broken rule is a [`SettingError`] naming
//! the key within the module's section, and `config.rs` prefixes the section so that the
//! message names the full key (`key `dqn.gamma` = 1.5: must be in (0, 1)`).
//!
//! The rules a schema can state (a number's range, a count's range, a choice of names, a list
//! of them, an interval) are checked by the functions here ([`number`], [`count`],
//! [`choice`], [`list`], [`interval`]), which also record them when asked
//! ([`recorded_rules`]): validating the defaults with the recorder on lists every key's rule
//! as the check enforces it, and the OpenAPI document states them (a sweep's
//! configurations). Rules across keys (`min < max`, a grid's ends at the configured speeds)
//! stay code that records nothing; the document says so.
//!
//! The shells' own settings live here too ([`service`], the `[service]` section, which the
//! server, the worker and the jobs read), so that `config.rs` assembles the sections without
//! importing a shell.

pub mod service;

use std::cell::RefCell;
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

/// One end of a [`Range`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct End {
    /// Where.
    pub at: f64,
    /// Whether the end itself is allowed.
    pub inclusive: bool,
}

/// The finite numbers (or counts) a setting may hold: between optional ends, with an
/// optional unit for the message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    /// The lower end, if any.
    pub lo: Option<End>,
    /// The upper end, if any.
    pub hi: Option<End>,
    /// Unit of the message (`" s"`), or empty.
    pub unit: &'static str,
}

impl Range {
    const fn new(lo: Option<End>, hi: Option<End>) -> Self {
        Self { lo, hi, unit: "" }
    }

    /// Any finite number.
    pub const fn finite() -> Self {
        Self::new(None, None)
    }

    /// `[lo, hi]`.
    pub const fn closed(lo: f64, hi: f64) -> Self {
        Self::new(Some(End { at: lo, inclusive: true }), Some(End { at: hi, inclusive: true }))
    }

    /// `(lo, hi)`.
    pub const fn open(lo: f64, hi: f64) -> Self {
        Self::new(Some(End { at: lo, inclusive: false }), Some(End { at: hi, inclusive: false }))
    }

    /// `(lo, hi]`.
    pub const fn open_closed(lo: f64, hi: f64) -> Self {
        Self::new(Some(End { at: lo, inclusive: false }), Some(End { at: hi, inclusive: true }))
    }

    /// `> lo`.
    pub const fn above(lo: f64) -> Self {
        Self::new(Some(End { at: lo, inclusive: false }), None)
    }

    /// `>= lo`.
    pub const fn at_least(lo: f64) -> Self {
        Self::new(Some(End { at: lo, inclusive: true }), None)
    }

    /// `<= hi`.
    pub const fn at_most(hi: f64) -> Self {
        Self::new(None, Some(End { at: hi, inclusive: true }))
    }

    /// The same range, its message in `unit` (`"s"`).
    #[must_use]
    pub const fn unit(mut self, unit: &'static str) -> Self {
        self.unit = unit;
        self
    }

    /// Whether `v` is finite and within.
    pub fn contains(&self, v: f64) -> bool {
        let above = |e: &End| if e.inclusive { v >= e.at } else { v > e.at };
        let below = |e: &End| if e.inclusive { v <= e.at } else { v < e.at };
        v.is_finite() && self.lo.as_ref().is_none_or(above) && self.hi.as_ref().is_none_or(below)
    }

    /// The rule in words: `must be in (0, 1]`, or, with one end, `must be a finite number >
    /// 0` (numbers) or `must be at least 1` (counts).
    fn message(&self, counts: bool) -> String {
        let unit = if self.unit.is_empty() { String::new() } else { format!(" {}", self.unit) };
        match (self.lo, self.hi) {
            (Some(lo), Some(hi)) => format!(
                "must be in {}{}, {}{}{unit}",
                if lo.inclusive { '[' } else { '(' },
                lo.at,
                hi.at,
                if hi.inclusive { ']' } else { ')' }
            ),
            (Some(lo), None) if counts => {
                format!("must be at least {}{unit}", lo.at + f64::from(u8::from(!lo.inclusive)))
            }
            (None, Some(hi)) if counts => {
                format!("must be at most {}{unit}", hi.at - f64::from(u8::from(!hi.inclusive)))
            }
            (Some(lo), None) => {
                format!("must be a finite number {} {}{unit}", if lo.inclusive { ">=" } else { ">" }, lo.at)
            }
            (None, Some(hi)) => {
                format!("must be a finite number {} {}{unit}", if hi.inclusive { "<=" } else { "<" }, hi.at)
            }
            (None, None) => "must be a finite number".to_owned(),
        }
    }
}

/// What a schema can state about one setting, as its check enforces it.
#[derive(Clone, Debug, PartialEq)]
pub enum Rule {
    /// A finite number in a range.
    Number(Range),
    /// A whole number in a range.
    Count(Range),
    /// One of these names.
    Choice(&'static [&'static str]),
    /// A list of `min` to `max` (no bound: `None`) items, each obeying `item`, distinct if
    /// `unique`.
    List {
        /// The rule of every item.
        item: Box<Rule>,
        /// The fewest items.
        min: usize,
        /// The most items, if bounded.
        max: Option<usize>,
        /// Whether the items must differ.
        unique: bool,
    },
    /// `[lo, hi]`, two finite numbers (that `lo <= hi` is a rule across the two, which
    /// schemas cannot state).
    Interval,
    /// A list of regions: objects with an optional [`Rule::Interval`] per axis named.
    Regions(&'static [&'static str]),
}

/// What a recording holds: the section being checked (`dqn.`), and the rules so far.
type Recording = (String, Vec<(String, Rule)>);

thread_local! {
    /// The rules recorded by [`recorded_rules`]'s run.
    static RECORDER: RefCell<Option<Recording>> = const { RefCell::new(None) };
}

fn record(key: &str, rule: Rule) {
    RECORDER.with(|r| {
        if let Some((section, rules)) = r.borrow_mut().as_mut() {
            rules.push((format!("{section}{key}"), rule));
        }
    });
}

/// The rules `check` applies, with their full keys (`check` calls each section's validation
/// inside [`section`]).
pub fn recorded_rules(check: impl FnOnce()) -> Vec<(String, Rule)> {
    RECORDER.with(|r| *r.borrow_mut() = Some((String::new(), Vec::new())));
    check();
    RECORDER.with(|r| r.borrow_mut().take().map(|(_, rules)| rules).unwrap_or_default())
}

/// Runs the validation of section `name`: its errors name the full key, and the rules it
/// records are recorded under it.
pub fn section(name: &str, check: impl FnOnce() -> Result<(), SettingError>) -> Result<(), SettingError> {
    let outer = RECORDER.with(|r| {
        r.borrow_mut().as_mut().map(|(section, _)| {
            let inner = format!("{section}{name}.");
            std::mem::replace(section, inner)
        })
    });
    let checked = check();
    if let Some(outer) = outer {
        RECORDER.with(|r| r.borrow_mut().as_mut().map(|(section, _)| *section = outer));
    }
    checked.map_err(|e| e.within(name))
}

/// `v` must be a finite number in `range`.
pub fn number(key: &str, v: f64, range: Range) -> Result<(), SettingError> {
    record(key, Rule::Number(range));
    if range.contains(v) { Ok(()) } else { Err(SettingError::new(key, v, &range.message(false))) }
}

/// Count `v` must lie in `range`.
pub fn count<T: Copy + fmt::Display + TryInto<u64>>(key: &str, v: T, range: Range) -> Result<(), SettingError> {
    record(key, Rule::Count(range));
    #[allow(clippy::cast_precision_loss)] // counts beyond 2^53 are out of every range here
    let ok = v.try_into().is_ok_and(|n: u64| range.contains(n as f64));
    if ok { Ok(()) } else { Err(SettingError::new(key, v, &range.message(true))) }
}

/// `v` must be finite and positive.
pub fn positive(key: &str, v: f64) -> Result<(), SettingError> {
    number(key, v, Range::above(0.0))
}

/// `v` must be finite and not negative.
pub fn non_negative(key: &str, v: f64) -> Result<(), SettingError> {
    number(key, v, Range::at_least(0.0))
}

/// `v` is one of the names of its (serde) enum: nothing to check, as it was read as one,
/// but the names are recorded for the schema.
pub fn choice<'de, T: serde::Deserialize<'de>>(key: &str, _v: &T) {
    record(key, Rule::Choice(serde_aux::serde_introspection::serde_introspect::<T>()));
}

/// `values` must hold `min` to `max` counts, each in `range`: `needs 1 to n widths in [1,
/// 4096]` names them as `what`.
pub fn counts(key: &str, values: &[usize], min: usize, range: Range, what: &str) -> Result<(), SettingError> {
    record(key, Rule::List { item: Box::new(Rule::Count(range)), min, max: None, unique: false });
    #[allow(clippy::cast_precision_loss)] // as in `count`
    let ok = values.len() >= min && values.iter().all(|&w| range.contains(w as f64));
    if ok {
        Ok(())
    } else {
        let within = range.message(true).replace("must be in ", "");
        Err(SettingError::new(key, format!("{values:?}"), &format!("needs {min} to n {what} in {within}")))
    }
}

/// `[lo, hi]` must be two finite numbers with `lo <= hi`.
pub fn interval(key: &str, lo: f64, hi: f64, shown: impl fmt::Display) -> Result<(), SettingError> {
    record(key, Rule::Interval);
    if lo.is_finite() && hi.is_finite() && lo <= hi {
        Ok(())
    } else {
        Err(SettingError::new(key, shown, "must be [lo, hi] with finite lo <= hi"))
    }
}

/// Records that `key` holds a list of regions over `axes` (each region's intervals are
/// checked by the caller, one by one).
pub fn regions(key: &str, axes: &'static [&'static str]) {
    record(key, Rule::Regions(axes));
}

/// Records that `key` holds a list of `min` to `max` distinct names of `T` (the check is the
/// caller's, whose message says more).
pub fn names<'de, T: serde::Deserialize<'de>>(key: &str, min: usize, max: usize) {
    let item = Box::new(Rule::Choice(serde_aux::serde_introspection::serde_introspect::<T>()));
    record(key, Rule::List { item, min, max: Some(max), unique: true });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_hold_their_ends_as_written_and_say_so() {
        let r = Range::open_closed(0.0, 1.0);
        assert!(!r.contains(0.0) && r.contains(1e-9) && r.contains(1.0) && !r.contains(1.0 + 1e-9));
        assert!(!Range::at_least(0.0).contains(f64::NAN) && !Range::above(0.0).contains(f64::INFINITY));
        assert_eq!(number("cfl", 1.5, r).unwrap_err().to_string(), "key `cfl` = 1.5: must be in (0, 1]");
        let lookahead = Range::closed(0.0, 30.0).unit("s");
        assert_eq!(number("l", -1.0, lookahead).unwrap_err().message, "must be in [0, 30] s");
        assert_eq!(count("n", 0, Range::at_least(1.0)).unwrap_err().message, "must be at least 1");
        assert_eq!(count("n", 7, Range::at_most(5.0)).unwrap_err().message, "must be at most 5");
        assert!(count("n", 5, Range::at_most(5.0)).is_ok());
        let widths = counts("hidden", &[], 1, Range::closed(1.0, 4096.0), "widths").unwrap_err();
        assert_eq!(widths.message, "needs 1 to n widths in [1, 4096]");
        assert!(counts("hidden", &[4096], 1, Range::closed(1.0, 4096.0), "widths").is_ok());
        assert!(interval("a", 1.0, 0.0, "[1, 0]").is_err() && interval("a", 0.0, 0.0, "[0, 0]").is_ok());
    }

    #[test]
    fn the_recorder_names_each_rule_by_its_full_key_and_records_only_when_asked() {
        #[derive(serde::Deserialize)]
        #[serde(rename_all = "kebab-case")]
        enum Loss {
            Huber,
            MeanSquare,
        }
        let check = || {
            section("dqn", || {
                choice("loss", &Loss::Huber);
                section("reward", || positive("goal", 1.0))?;
                number("gamma", 1.5, Range::open(0.0, 1.0))
            })
        };
        let mut outcome = None;
        let rules = recorded_rules(|| outcome = Some(check()));
        // The error still names the full key, and the rules checked before it were recorded.
        assert_eq!(outcome.unwrap().unwrap_err().to_string(), "key `dqn.gamma` = 1.5: must be in (0, 1)");
        assert_eq!(
            rules,
            [
                ("dqn.loss".to_owned(), Rule::Choice(&["huber", "mean-square"])),
                ("dqn.reward.goal".to_owned(), Rule::Number(Range::above(0.0))),
                ("dqn.gamma".to_owned(), Rule::Number(Range::open(0.0, 1.0))),
            ]
        );
        let _ = (Loss::MeanSquare, check());
        assert!(recorded_rules(|| ()).is_empty(), "nothing is recorded outside a recording");
    }

    #[test]
    fn a_key_within_a_section_is_named_in_full() {
        let e = positive("gamma", -1.0).unwrap_err().within("dqn");
        assert_eq!(e.to_string(), "key `dqn.gamma` = -1: must be a finite number > 0");
        assert!(non_negative("x", 0.0).is_ok() && non_negative("x", f64::NAN).is_err());
    }
}
