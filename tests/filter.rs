//! The HJ safety filter keeps its promise (docs/model.md, "The safety filter"), on the quick
//! profile's artifacts made by the real binary: from states across the grid with
//! `V > margin`, the filtered AV (over a random policy and over a learned one) against the
//! worst-case cyclist for the horizon keeps `V_{T-t} > 0` except where the simulator's vehicle
//! cannot do what the game assumes; against the test events' cyclists it always does; and in
//! Table I the filtered rows spend fewer states unsafe than the same policies without it,
//! with no collision.

use std::ops::ControlFlow;

mod common;

use cyclesafe::app::filter_check::{FilterCheck, check_filter};
use cyclesafe::eval::EvalPolicy;
use cyclesafe::nav::NavSettings;
use cyclesafe::nav::invariance::Cause;
use cyclesafe::reach::ValueFunctionName;

#[test]
fn the_filter_keeps_its_promise_and_earns_its_rows() {
    let config = common::config();
    let artifacts = cyclesafe::app::Artifacts::load(&config, None).unwrap();
    let splits = cyclesafe::app::Context::new(config.clone()).unwrap().splits().unwrap();
    let nav = NavSettings::from_config(&config);
    let test = cyclesafe::app::scenarios(&splits[2], &nav);

    let check = FilterCheck { runs: 500, ..FilterCheck::default() };
    let report = check_filter(&config, &artifacts, &test, check).unwrap();
    assert_eq!(report.rows.len(), 6, "random, learned and random without the filter, for each value function");
    for row in &report.rows {
        let (w, e) = (&row.worst_case, &row.events);
        println!(
            "{} {} filtered={}: worst case {}/{} broken, {} reached V_T <= 0; events {}/{} broken",
            row.value_function.as_str(),
            row.underneath,
            row.filtered,
            w.broken_promises,
            w.runs,
            w.unsafe_runs,
            e.broken_promises,
            e.runs
        );
        assert_eq!(w.runs, 500);
        if !row.filtered {
            // Without the filter a random policy breaks the promise in many runs: the check
            // can fail.
            assert!(w.broken_promises >= 25, "{row:?}");
            continue;
        }
        // With it, at most 2 % of the worst-case runs break the start's promise, each where
        // the simulator's vehicle lacks what the game gives it (or, for at most two in 500,
        // the one-step decision and the discrete actions: one before the tube kept the
        // minimum over time, two since, its V_(T-t) being no larger).
        assert!(
            w.broken_promises <= 10,
            "{:?}: {} of {} runs broke the promise",
            row.underneath,
            w.broken_promises,
            w.runs
        );
        let unexplained =
            row.failures.iter().filter(|r| r.min_promise <= 0.0 && r.cause == Some(Cause::Discretisation)).count();
        assert!(unexplained <= 2, "{row:?}");
        // Against the recorded cyclists, no run breaks it.
        assert_eq!(e.broken_promises, 0, "{row:?}");
        assert!(e.runs > 0);
    }
    // The filter makes the difference: the same random runs break the promise far more often
    // without it.
    for name in ValueFunctionName::ALL {
        let find = |filtered: bool| {
            report.rows.iter().find(|r| r.value_function == name && r.underneath == "random" && r.filtered == filtered)
        };
        let (on, off) = (find(true).unwrap(), find(false).unwrap());
        assert!(5 * on.worst_case.broken_promises < off.worst_case.broken_promises, "{on:?} vs {off:?}");
    }

    // Table I: each filtered row spends no more states unsafe than its policy alone under
    // both yardsticks (fewer in all), with no collision.
    let values = &artifacts.values;
    let (_, summary) = cyclesafe::app::evaluate_test_events(
        &config,
        &nav,
        values,
        cyclesafe::app::Contestants { trained: artifacts.policies.iter().collect(), custom: &[] },
        &splits[2],
        ValueFunctionName::Comfort,
        |_, _| ControlFlow::Continue(()),
    )
    .unwrap();
    assert_eq!(summary.tables.len(), 2);
    for table in &summary.tables {
        let row = |p: EvalPolicy| table.rows.iter().find(|r| r.policy == p).unwrap();
        let mut fewer = 0;
        for (filtered, alone) in
            [(EvalPolicy::Fisac19Filtered, EvalPolicy::Fisac19), (EvalPolicy::OursFiltered, EvalPolicy::Ours)]
        {
            let (f, a) = (row(filtered), row(alone));
            assert!(f.unsafe_percent.estimate <= a.unsafe_percent.estimate, "{:?}: {f:?} vs {a:?}", table.scored_by);
            fewer += usize::from(f.unsafe_percent.estimate < a.unsafe_percent.estimate);
            assert_eq!(f.collisions.estimate, 0.0, "{:?}: {f:?}", table.scored_by);
            assert!(f.filter_interventions > 0.0);
        }
        assert!(fewer >= 1, "the filter removes unsafe states somewhere: {:?}", table.scored_by);
        let d = table.differences.iter().find(|d| d.a == EvalPolicy::OursFiltered && d.b == EvalPolicy::Ours).unwrap();
        assert!(d.unsafe_percent.hi <= 0.0, "{d:?}");
    }
}
