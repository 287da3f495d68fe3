//! The HJ safety filter keeps its promise (docs/model.md section 5, "The safety filter"),
//! on the quick profile's artifacts made by the real binary: from states with `V > margin`
//! that the filter certifies (its backup keeps `V` above the margin from them) drawn across
//! the grid, near the margin and at the edges, the filtered AV (over a random policy and over
//! a learned one) against the worst-case cyclist and against its best reply to the chosen
//! action, for 10 s, never reaches `V <= 0` on the grid and never collides, and most drawn
//! starts are certified; the same random policy without the filter collides often (the check
//! can fail); against the test events' cyclists none collides while the cyclist stays within
//! the game's boxes; and in Table I the filtered rows spend fewer states unsafe than the same
//! policies without it, with no collision.

use std::ops::ControlFlow;

mod common;

use cyclesafe::app::filter_check::{FilterCheck, check_filter};
use cyclesafe::eval::EvalPolicy;
use cyclesafe::nav::NavSettings;
use cyclesafe::nav::invariance::Starts;
use cyclesafe::reach::ValueFunctionName;

#[test]
fn the_filter_keeps_its_promise_and_earns_its_rows() {
    let config = common::config();
    let artifacts = cyclesafe::app::Artifacts::load(&config, None).unwrap();
    let splits = cyclesafe::app::Context::new(config.clone()).unwrap().splits().unwrap();
    let nav = NavSettings::from_config(&config);
    let test = cyclesafe::app::scenarios(&splits[2], &nav);

    let runs = 300;
    let check = FilterCheck { runs, ..FilterCheck::default() };
    let report = check_filter(&config, &artifacts, &test, &check).unwrap();
    for (name, game, horizon, converged) in &report.values {
        assert_eq!((game.as_str(), *converged), ("speed-4d", Some(true)), "V_{name} solved to {horizon} s");
    }
    // Per value function: random and learned underneath, each against two adversaries from
    // three kinds of start and the recorded cyclists; and random without the filter.
    assert_eq!(report.rows.len(), 2 * (2 * (2 * 3 + 1) + 1), "{:?}", report.rows.len());
    for row in &report.rows {
        let s = &row.summary;
        println!(
            "V_{} / {} / {:?} / {:?} filtered={}: {} runs, {} reached V <= 0 ({} on the grid), {} collided, {} left the grid",
            row.value_function.as_str(),
            row.underneath,
            row.adversary,
            row.starts,
            row.filtered,
            s.runs,
            s.unsafe_runs,
            s.unsafe_on_grid,
            s.collisions,
            s.left_grid
        );
        if !row.filtered {
            // Without the filter a random policy reaches V <= 0 in many runs: the check can
            // fail.
            assert!(s.unsafe_runs >= runs / 10 && s.collisions > 0, "{row:?}");
            continue;
        }
        match row.adversary {
            Some(_) => {
                assert_eq!(s.runs, runs);
                // None reaches V <= 0, on the grid or off it, and none collides.
                assert_eq!((s.unsafe_runs, s.collisions), (0, 0), "{:?}", row.failures);
                // Starts with V > margin that the backup cannot keep above it are few away
                // from the margin, and a minority near it.
                let refused = row.uncertified_starts.unwrap();
                let bound = if row.starts == Some(Starts::NearMargin) { runs / 2 } else { runs / 10 };
                assert!(refused < bound, "{refused} starts refused for {runs} runs: {row:?}");
            }
            None => {
                assert!(s.runs > 0);
                assert_eq!(s.within_boxes_collisions, 0, "{:?}", row.failures);
            }
        }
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
