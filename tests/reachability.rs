//! The solver against known answers: a closed form with convergence under refinement,
//! invariants of the avoid tube, and symmetry, in the paper's 3-D game; in the 4-D game with
//! the vehicle's speed the same closed form where the speeds cannot saturate, invariants,
//! symmetry and convergence.

use std::ops::ControlFlow;

use cyclesafe::config::Config;
use cyclesafe::reach::closed_form::LongitudinalGame;
use cyclesafe::reach::dynamics::DisturbanceField;
use cyclesafe::reach::{Encounter, ReachProblem};
use ndarray::{ArrayD, Axis, Dimension, Zip};

/// The quick profile in the paper's game, with `overrides`.
fn config(overrides: &[&str]) -> Config {
    let mut o: Vec<String> = vec!["reachability.game=\"paper-3d\"".into()];
    o.extend(overrides.iter().map(|s| s.to_string()));
    Config::load(Some("quick"), None, &o).expect("test configuration is valid")
}

/// The quick profile in the game with speed, with `overrides`.
fn speed_config(overrides: &[&str]) -> Config {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Config::load(Some("quick"), None, &o).expect("test configuration is valid")
}

fn solve(problem: &ReachProblem, field: Option<DisturbanceField>) -> ArrayD<f32> {
    let game = match field {
        Some(f) => problem.game(f),
        None => problem.nominal_game(),
    };
    problem.solve(&game, |_| ControlFlow::Continue(())).expect("solve succeeds").values
}

/// Mean and maximum error against the closed form on the `dy = 0` slice, away from the
/// grid's edges, for a grid with `n_dx x n_dv` nodes.
fn longitudinal_errors(n_dx: usize, n_dv: usize, scheme: &str) -> (f64, f64) {
    let c = config(&[
        &format!("reachability.paper.grid.dx={{ min = -20.0, max = 40.0, nodes = {n_dx} }}"),
        &format!("reachability.paper.grid.dv={{ min = -10.0, max = 10.0, nodes = {n_dv} }}"),
        "reachability.paper.grid.dy={ min = -1.0, max = 1.0, nodes = 5 }",
        "dynamics.vehicle.lateral_velocity=[0.0, 0.0]",
        "dynamics.cyclist_nominal.lateral_velocity=[0.0, 0.0]",
        &format!("reachability.spatial_scheme=\"{scheme}\""),
    ]);
    let problem = cyclesafe::app::reach_problem(&c);
    let values = solve(&problem, None);
    let d = &c.dynamics;
    let exact = LongitudinalGame {
        accel_ahead: d.cyclist_nominal.accel.lo - d.vehicle.accel.lo,
        accel_behind: d.cyclist_nominal.accel.hi - d.vehicle.accel.hi,
        radius: d.collision_radius,
        horizon: c.reachability.horizon(),
    };
    let grid = problem.grid;
    let k0 = grid.axes[2].nodes / 2;
    assert_eq!(grid.axes[2].coordinate(k0), 0.0);
    let (mut sum, mut max, mut count) = (0.0, 0.0f64, 0usize);
    for i in 0..grid.axes[0].nodes {
        for j in 0..grid.axes[1].nodes {
            let [dx, dv, ..] = grid.state(&[i, j, k0]);
            if !(-15.0..=35.0).contains(&dx) || !(-8.0..=8.0).contains(&dv) {
                continue;
            }
            let e = (f64::from(values[[i, j, k0]]) - exact.value(dx, dv)).abs();
            sum += e;
            max = max.max(e);
            count += 1;
        }
    }
    (sum / count as f64, max)
}

#[test]
fn longitudinal_closed_form_converges_under_refinement() {
    let levels = [(31, 21), (61, 41), (121, 81), (241, 161)];
    let errors: Vec<(f64, f64)> = levels.iter().map(|&(a, b)| longitudinal_errors(a, b, "weno5")).collect();
    for (w, ((n0, n1), (mean, max))) in errors.windows(2).zip(levels.iter().skip(1).zip(&errors[1..])) {
        let order = (w[0].0 / w[1].0).log2();
        eprintln!("grid {n0} x {n1}: mean error {mean:.4} m, max error {max:.4} m, observed order (mean) {order:.2}");
    }
    for w in errors.windows(2) {
        assert!(w[1].0 < w[0].0, "mean error must shrink under refinement: {errors:?}");
        assert!(w[1].1 < w[0].1, "max error must shrink under refinement: {errors:?}");
    }
    let last = errors.len() - 1;
    let order = (errors[last - 1].0 / errors[last].0).log2();
    // The value has kinks (at dx = 0 and where the closest approach reaches T), so first
    // order is what a consistent scheme attains in the mean.
    assert!(order > 0.8, "observed order {order:.2} in the mean: {errors:?}");
    assert!(errors[last].0 < 0.02, "mean error on the finest grid: {errors:?}");
    assert!(errors[last].1 < 0.35, "max error on the finest grid: {errors:?}");
}

#[test]
fn time_to_unsafe_agrees_with_the_longitudinal_closed_form() {
    use cyclesafe::reach::TimeToUnsafe;
    let c = config(&[
        "reachability.paper.grid.dx={ min = -20.0, max = 40.0, nodes = 121 }",
        "reachability.paper.grid.dv={ min = -10.0, max = 10.0, nodes = 81 }",
        "reachability.paper.grid.dy={ min = -1.0, max = 1.0, nodes = 5 }",
        "dynamics.vehicle.lateral_velocity=[0.0, 0.0]",
        "dynamics.cyclist_nominal.lateral_velocity=[0.0, 0.0]",
    ]);
    let problem = cyclesafe::app::reach_problem(&c);
    let game = problem.nominal_game();
    let solution = problem.solve(&game, |_| ControlFlow::Continue(())).expect("solve succeeds");
    let vf = problem.solved(&solution, &game);
    let d = &c.dynamics;
    let exact = |horizon: f64| LongitudinalGame {
        accel_ahead: d.cyclist_nominal.accel.lo - d.vehicle.accel.lo,
        accel_behind: d.cyclist_nominal.accel.hi - d.vehicle.accel.hi,
        radius: d.collision_radius,
        horizon,
    };
    let (step, horizon) = (c.reachability.tube_step, c.reachability.horizon());
    let grid = &problem.grid;
    let k0 = grid.axes[2].nodes / 2;
    let nodes: Vec<([usize; 2], [f64; 3])> = (0..grid.axes[0].nodes)
        .flat_map(|i| {
            (0..grid.axes[1].nodes).map(move |j| {
                let s = grid.state(&[i, j, k0]);
                ([i, j], [s[0], s[1], s[2]])
            })
        })
        .filter(|(_, s)| (-15.0..=35.0).contains(&s[0]) && (-8.0..=8.0).contains(&s[1]))
        .collect();
    // The discretisation error: the largest |V_tau - exact V_tau| at these nodes over the
    // stored horizons.
    let mut band = 0.0f64;
    for (k, &tau) in solution.slice_horizons.iter().enumerate() {
        for ([i, j], s) in &nodes {
            let (i, j) = (*i, *j);
            let v = f64::from(solution.tube[[k, i, j, k0]]);
            band = band.max((v - exact(tau).value(s[0], s[1])).abs());
        }
    }
    let (mut crossing, mut beyond) = (0usize, 0usize);
    for (_, s) in &nodes {
        let numeric = vf.time_to_unsafe(&Encounter::relative(*s)).unwrap().expect("the function has its times");
        match exact(horizon).time_to_unsafe(s[0], s[1]) {
            // Safe for the whole horizon by more than the error: so numerically.
            None if exact(horizon).value(s[0], s[1]) > band => {
                assert_eq!(numeric, TimeToUnsafe::Beyond, "{s:?}");
                beyond += 1;
            }
            // A crossing where the exact value is clear of zero a step either side: the
            // numerical time lies within a step of the exact one.
            Some(t)
                if t > step
                    && exact(t - step).value(s[0], s[1]) > band
                    && exact((t + step).min(horizon)).value(s[0], s[1]) < -band =>
            {
                let TimeToUnsafe::Within(n) = numeric else { panic!("{s:?}: exact {t} s, numerically beyond") };
                assert!((n - t).abs() <= step, "{s:?}: exact {t} s, numerically {n} s");
                crossing += 1;
            }
            _ => {}
        }
    }
    eprintln!("discretisation error {band:.3} m; {crossing} crossings within a step, {beyond} beyond the horizon");
    assert!(crossing > 50 && beyond > 50, "{crossing} crossings and {beyond} beyond checked");
}

#[test]
fn lower_order_schemes_also_converge_and_weno5_is_most_accurate() {
    let weno = longitudinal_errors(121, 81, "weno5");
    for scheme in ["upwind1", "eno2"] {
        let coarse = longitudinal_errors(61, 41, scheme);
        let fine = longitudinal_errors(121, 81, scheme);
        eprintln!("{scheme}: mean error {:.4} -> {:.4} m", coarse.0, fine.0);
        assert!(fine.0 < coarse.0, "{scheme} must converge: {coarse:?} -> {fine:?}");
        assert!(weno.0 <= fine.0, "weno5 {weno:?} vs {scheme} {fine:?}");
    }
}

#[test]
fn value_never_exceeds_the_target() {
    let c = config(&[]);
    let problem = cyclesafe::app::reach_problem(&c);
    let values = solve(&problem, None);
    Zip::from(&values).and(&problem.target).for_each(|&v, &g| assert!(v <= g, "{v} > {g}"));
    // The collision disc itself is unsafe.
    Zip::from(&values).and(&problem.target).for_each(|&v, &g| assert!(g > 0.0 || v <= 0.0));
}

fn unsafe_count(values: &ArrayD<f32>) -> usize {
    values.iter().filter(|&&v| v <= 0.0).count()
}

/// Every node unsafe under `a` by more than `band` is unsafe under `b`: the unsafe set of
/// `a` lies inside that of `b`, up to numerical diffusion across the zero level (LLF
/// dissipation moves values by a small fraction of the grid spacing near kinks).
fn assert_unsafe_inclusion(a: &ArrayD<f32>, b: &ArrayD<f32>, band: f32, what: &str) {
    let violations = Zip::from(a).and(b).fold(0usize, |n, &x, &y| n + usize::from(x <= -band && y > 0.0));
    let near = Zip::from(a).and(b).fold(0usize, |n, &x, &y| n + usize::from(x <= 0.0 && y > 0.0));
    eprintln!("{what}: {near} nodes leave the unsafe set, all within {band} m of V = 0: {}", violations == 0);
    assert_eq!(violations, 0, "{what}: {violations} nodes unsafe by more than {band} m became safe");
    assert!(unsafe_count(b) > unsafe_count(a), "{what}: the unsafe set must grow");
}

/// The paper's default grid: fine enough that diffusion stays within a tenth of the spacing.
fn default_grid(overrides: &[&str]) -> ReachProblem {
    let mut o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let d = Config::defaults().reachability.paper.grid;
    for (name, a) in [("dx", d.dx), ("dv", d.dv), ("dy", d.dy)] {
        o.push(format!(
            "reachability.paper.grid.{name}={{ min = {:?}, max = {:?}, nodes = {} }}",
            a.min, a.max, a.nodes
        ));
    }
    let o: Vec<&str> = o.iter().map(String::as_str).collect();
    cyclesafe::app::reach_problem(&config(&o))
}

#[test]
fn unsafe_set_grows_with_the_horizon() {
    let mut previous: Option<ArrayD<f32>> = None;
    for t in ["1.0", "2.0", "3.0"] {
        let values = solve(
            &default_grid(&[&format!("reachability.paper.horizon={t}"), "reachability.paper.slice_step=1.0"]),
            None,
        );
        if let Some(p) = &previous {
            assert_unsafe_inclusion(p, &values, 0.05, &format!("T -> {t} s"));
        }
        previous = Some(values);
    }
}

#[test]
fn unsafe_set_grows_with_the_disturbance_box() {
    let problem = default_grid(&[]);
    let nominal = solve(&problem, None);
    let startled = solve(&problem, Some(DisturbanceField::Uniform(problem.startled)));
    assert_unsafe_inclusion(&nominal, &startled, 0.05, "nominal -> startled box");
    // A discomfort region in between.
    let c = config(&["comfort.map=\"boxes\"", "comfort.discomfort_boxes=[{ dx = [-8.0, 8.0], dy = [-2.0, 2.0] }]"]);
    let field = cyclesafe::app::configured_comfort_field(&c, &problem).expect("boxes configured");
    let comfort = solve(&problem, Some(field));
    assert_unsafe_inclusion(&nominal, &comfort, 0.05, "nominal -> comfort boxes");
    assert_unsafe_inclusion(&comfort, &startled, 0.05, "comfort boxes -> startled everywhere");
}

#[test]
fn startled_everywhere_per_node_equals_startled_as_nominal() {
    let c = config(&[]);
    let problem = cyclesafe::app::reach_problem(&c);
    let everywhere = problem.field_of_regions(&[cyclesafe::reach::sets::Region::default()]);
    let per_node = solve(&problem, Some(everywhere));
    let c2 = config(&[
        "dynamics.cyclist_nominal.accel=[-5.0, 1.5]",
        "dynamics.cyclist_nominal.lateral_velocity=[-1.2, 1.2]",
    ]);
    let as_nominal = solve(&cyclesafe::app::reach_problem(&c2), None);
    let diff = Zip::from(&per_node).and(&as_nominal).fold(0.0f32, |m, &a, &b| m.max((a - b).abs()));
    assert!(diff <= 1e-6, "max difference {diff}");
}

#[test]
fn default_problem_is_symmetric_in_lateral_range() {
    for c in [config(&[]), speed_config(&[])] {
        let problem = cyclesafe::app::reach_problem(&c);
        let values = solve(&problem, None);
        let mut mirrored = values.clone();
        mirrored.invert_axis(Axis(2));
        let diff = Zip::from(&values).and(&mirrored).fold(0.0f32, |m, &a, &b| m.max((a - b).abs()));
        assert!(diff < 1e-4, "{}: asymmetry {diff}", problem.model.game_name());
    }
}

#[test]
fn queries_interpolate_the_solution_and_report_outside() {
    let c = config(&[]);
    let vf = nominal_value(&c);
    let node = vf.grid().state(&[10, 5, 4]);
    let at = |s: [f64; 3]| Encounter::relative(s);
    assert_eq!(vf.at(&at([node[0], node[1], node[2]])).unwrap().value, f64::from(vf.values()[[10, 5, 4]]));
    // Far ahead and opening: safe.
    let q = vf.query(&at([30.0, 5.0, 0.0])).unwrap();
    assert!(q.inside() && !q.unsafe_ && q.value > 20.0, "{q:?}");
    // Right behind the vehicle and closing fast: unsafe.
    let q = vf.query(&at([-2.0, 8.0, 0.0])).unwrap();
    assert!(q.inside() && q.unsafe_, "{q:?}");
    // Off the grid the answer says so and stays within [-r, g(s)].
    for s in [[41.0, 0.0, 0.0], [5.0, -40.0, 0.0], [0.5, 30.0, 0.2], [-60.0, 3.0, 9.0]] {
        let q = vf.query(&at(s)).unwrap();
        assert_eq!(q.rule, cyclesafe::reach::ValueRule::Extrapolated, "{s:?}");
        assert!((-1.0..=s[0].hypot(s[2]) - 1.0).contains(&q.value), "{s:?}: {q:?}");
    }
    // Closing at 40 m/s from 5 m is a collision the vehicle cannot avoid.
    assert!(vf.query(&at([5.0, -40.0, 0.0])).unwrap().unsafe_);
    // Not a number: an error, not a value.
    assert!(vf.query(&at([f64::NAN, 0.0, 0.0])).is_err());
}

#[test]
fn the_game_with_speed_needs_the_speed_within_its_range() {
    use cyclesafe::reach::StateError;
    let c = speed_config(&[]);
    let vf = nominal_value(&c);
    assert_eq!(vf.query(&Encounter::relative([10.0, -2.0, 1.0])).unwrap_err(), StateError::MissingSpeed);
    assert!(matches!(
        vf.query(&Encounter::with_speed([10.0, -2.0, 1.0], 31.0)).unwrap_err(),
        StateError::SpeedOutOfRange { .. }
    ));
    assert!(matches!(
        vf.query(&Encounter::with_speed([10.0, -2.0, 1.0], -0.5)).unwrap_err(),
        StateError::SpeedOutOfRange { .. }
    ));
    // At a node the value is the node's: (dx, v_c, dy, v) = (dx, dv + v, dy, v).
    let n = [12, 2, 4, 3];
    let s = vf.grid().state(&n);
    let e = Encounter::with_speed([s[0], s[1] - s[3], s[2]], s[3]);
    assert!((vf.at(&e).unwrap().value - f64::from(vf.values()[&n[..]])).abs() < 1e-5);
    // Standing still right behind a cyclist that can stop: the vehicle cannot reverse, but
    // neither can the cyclist; stopping keeps it safe. A cyclist at 5 m/s 1.5 m behind a
    // stopped vehicle on its line rides into it: unsafe.
    assert!(vf.at(&Encounter::with_speed([-1.5, 5.0, 0.0], 0.0)).unwrap().value <= 0.0);
}

#[test]
fn cancelled_solve_says_where_it_stopped() {
    let problem = cyclesafe::app::reach_problem(&config(&[]));
    let err = problem
        .solve(
            &problem.nominal_game(),
            |p| if p.step == 3 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) },
        )
        .unwrap_err();
    assert!(matches!(err, cyclesafe::reach::SolveError::Cancelled { step: 3, .. }), "{err}");
}

/// A discomfort zone around the cyclist (docs/model.md section 3, the paper's Figure 1 finding) adds
/// unsafe states next to it and none where the zone cannot be reached within the horizon.
///
/// Known answer: outside the zone the cyclist has the nominal box, so a state from which no
/// trajectory (under any inputs, nominal until the zone is entered) reaches the zone within
/// `T` has exactly its nominal value. With `T = 1 s`, `|d(dy)/dt| <= 0.5 + 1` and
/// `|d(dv)/dt| <= 5`, the zone is reachable only from `|dy| <= 1 + 1.5` and from `dx` within
/// `max |dv| + 2.5` of its `dx` range.
#[test]
fn a_discomfort_zone_adds_unsafe_states_near_it_and_none_far_away() {
    let c = config(&[
        "reachability.paper.horizon=1.0",
        "reachability.paper.grid.dx={ min = -20.0, max = 40.0, nodes = 61 }",
        "reachability.paper.grid.dv={ min = -6.0, max = 6.0, nodes = 25 }",
        "reachability.paper.grid.dy={ min = -4.0, max = 4.0, nodes = 33 }",
        "comfort.map=\"boxes\"",
        // Close to the cyclist, the vehicle behind it and slower than it.
        "comfort.discomfort_boxes=[{ dx = [1.0, 5.0], dv = [-1.0, 3.0], dy = [-1.0, 1.0] }]",
    ]);
    let problem = cyclesafe::app::reach_problem(&c);
    let nominal = solve(&problem, None);
    let comfort = solve(&problem, cyclesafe::app::configured_comfort_field(&c, &problem));
    let grid = &problem.grid;
    let (dx_zone, dy_zone) = ((1.0, 5.0), 1.0);
    let dx_reach = 6.0 + 5.0 * 1.0 + 2.5;
    let dy_reach = dy_zone + 1.5;
    let (mut near, mut far, mut far_diff) = (0, 0, 0.0f32);
    for (n, &v) in comfort.indexed_iter() {
        let n = n.slice().to_vec();
        let [dx, _, dy, _] = grid.state(&n);
        // Unsafe only with the zone, beyond a 0.05 m band at the zero level.
        let extra = v <= 0.0 && nominal[&n[..]] > 0.05;
        let reachable = dx >= dx_zone.0 - dx_reach && dx <= dx_zone.1 + dx_reach && dy.abs() <= dy_reach;
        if reachable {
            near += usize::from(extra);
        } else {
            far += usize::from(extra);
            far_diff = far_diff.max((v - nominal[&n[..]]).abs());
        }
    }
    assert!(near >= 10, "the zone adds unsafe states near it ({near})");
    assert_eq!(far, 0, "no extra unsafe state where the zone cannot be reached");
    // Away from the zone the values agree up to the scheme's numerical domain of dependence.
    assert!(far_diff < 0.05, "largest change far from the zone: {far_diff} m");
}

#[test]
fn the_tube_lands_on_every_step_and_time_to_unsafe_agrees_with_it() {
    use cyclesafe::reach::TimeToUnsafe;
    let c = config(&[]);
    let problem = cyclesafe::app::reach_problem(&c);
    let game = problem.nominal_game();
    let solution = problem.solve(&game, |_| ControlFlow::Continue(())).expect("solve succeeds");
    let (step, horizon) = (c.reachability.slice_step(), c.reachability.horizon());
    // The solve lands on every multiple of the slice step, the last one the horizon.
    assert_eq!(solution.slice_horizons.len(), (horizon / step).round() as usize);
    for (k, tau) in solution.slice_horizons.iter().enumerate() {
        assert!((tau - step * (k + 1) as f64).abs() < 1e-9, "horizon {k}: {tau}");
    }
    assert_eq!(solution.tube.index_axis(Axis(0), solution.slice_horizons.len() - 1), solution.values);
    // The exact V_tau never rises with tau (the avoid tube only grows); the solver keeps
    // the minimum over time at every stored horizon, so neither does the stored tube, at any
    // node (docs/model.md section 2).
    let mut previous = problem.target.clone();
    let mut risen = 0usize;
    for slice in solution.tube.axis_iter(Axis(0)) {
        Zip::from(&slice).and(&previous).for_each(|&v, &p| risen += usize::from(v > p));
        previous = slice.to_owned();
    }
    assert_eq!(risen, 0, "V_tau rose with tau at {risen} node-horizons");
    // At every node the time to unsafe lies between the last stored horizon with V > 0 and
    // the first with V <= 0 (the solver notes it every checkpoint, finer than the slices);
    // none where V_T > 0; 0 where g <= 0.
    let vf = problem.solved(&solution, &game);
    let grid = &problem.grid;
    let (mut within, mut beyond) = (0, 0);
    for (n, &v_t) in solution.values.indexed_iter() {
        let n = n.slice().to_vec();
        let s = grid.state(&n);
        let e = Encounter::relative([s[0], s[1], s[2]]);
        let column: Vec<f32> = solution.tube.slice(ndarray::s![.., n[0], n[1], n[2]]).to_vec();
        match vf.time_to_unsafe(&e).unwrap().expect("the function has its times") {
            TimeToUnsafe::Beyond => {
                assert!(v_t > 0.0, "{s:?}: beyond the horizon but V_T = {v_t}");
                beyond += 1;
            }
            TimeToUnsafe::Within(t) => {
                within += 1;
                if vf.target_at(&s) <= 0.0 {
                    assert_eq!(t, 0.0, "{s:?}");
                    continue;
                }
                let first = column.iter().position(|&v| v <= 0.0).expect("some stored horizon is unsafe");
                let after = solution.slice_horizons[first];
                let before = if first == 0 { 0.0 } else { solution.slice_horizons[first - 1] };
                assert!(before < t && t <= after + 1e-12, "{s:?}: {t} not in ({before}, {after}]");
            }
        }
    }
    assert!(within > 0 && beyond > 0, "both kinds of state occur: {within} within, {beyond} beyond");
}

/// The game with speed where neither speed can reach an end of its range within the
/// horizon, and neither side moves sideways, is the longitudinal game of the closed form:
/// the same value as a function of `(dx, v_c - v)`.
#[test]
fn the_game_with_speed_away_from_its_speed_limits_is_the_longitudinal_closed_form() {
    let c = speed_config(&[
        "reachability.speed.grid.dx={ min = -20.0, max = 40.0, nodes = 121 }",
        "reachability.speed.grid.vc={ min = 0.0, max = 15.0, nodes = 31 }",
        "reachability.speed.grid.dy={ min = -1.0, max = 1.0, nodes = 5 }",
        "reachability.speed.grid.v={ min = 0.0, max = 30.0, nodes = 31 }",
        "dynamics.vehicle.max_yaw=0.001",
        "dynamics.cyclist_nominal.lateral_velocity=[0.0, 0.0]",
    ]);
    let mut problem = cyclesafe::app::reach_problem(&c);
    let horizon = 1.0;
    problem.settings.stop = cyclesafe::reach::Stop::At(horizon);
    problem.settings.slice_every = None;
    let values = solve(&problem, None);
    let d = &c.dynamics;
    let exact = LongitudinalGame {
        accel_ahead: d.cyclist_nominal.accel.lo - d.vehicle.accel.lo,
        accel_behind: d.cyclist_nominal.accel.hi - d.vehicle.accel.hi,
        radius: d.collision_radius,
        horizon,
    };
    // Within 1 s the vehicle's speed changes by at most 4 m/s and the cyclist's by at most
    // the nominal box's largest; keep both clear of their ends (and of the grid's ends by
    // the stencil).
    let (cyclist_down, cyclist_up) = (-d.cyclist_nominal.accel.lo * horizon, d.cyclist_nominal.accel.hi * horizon);
    let grid = &problem.grid;
    let k0 = grid.axes[2].nodes / 2;
    let (mut sum, mut max, mut count) = (0.0, 0.0f64, 0usize);
    for (n, &v) in values.indexed_iter() {
        let n = n.slice().to_vec();
        if n[2] != k0 {
            continue;
        }
        let [dx, vc, _, speed] = grid.state(&n);
        let clear = (-15.0..=35.0).contains(&dx)
            && vc - cyclist_down >= 1.5
            && vc + cyclist_up <= 15.0 - 1.5
            && speed + d.vehicle.accel.lo * horizon >= 1.5
            && speed + d.vehicle.accel.hi * horizon <= 30.0 - 1.5;
        if !clear {
            continue;
        }
        let e = (f64::from(v) - exact.value(dx, vc - speed)).abs();
        sum += e;
        max = max.max(e);
        count += 1;
    }
    let mean = sum / count as f64;
    eprintln!("{count} nodes: mean error {mean:.4} m, max error {max:.4} m");
    assert!(count > 1000, "{count} nodes compared");
    assert!(mean < 0.05 && max < 0.5, "mean error {mean} m, max {max} m");
}

/// The converged value is the safety value of the game: it never exceeds the target, it
/// has stopped changing (its last recorded change is below the tolerance), and solving on to
/// the cap (twice as long and more) only lowers it and leaves its unsafe set as it was, up
/// to a few nodes. (Its values keep falling slowly where both stand still on this coarse
/// grid: numerical dissipation that the minimum over time keeps; docs/model.md section 7.)
#[test]
fn the_game_with_speed_converges_and_its_unsafe_set_stays() {
    let c = speed_config(&["reachability.speed.horizon=30.0"]);
    let problem = cyclesafe::app::reach_problem(&c);
    let game = problem.nominal_game();
    let solution = problem.solve(&game, |_| ControlFlow::Continue(())).expect("solve succeeds");
    let tolerance = c.reachability.speed.tolerance;
    assert_eq!(solution.converged, Some(true), "quick grid converges: {:?}", solution.changes);
    let last = solution.changes.last().expect("compared at least once");
    assert!(last.1 < tolerance && (last.0 - solution.horizon).abs() < 1e-9, "{:?}", solution.changes);
    assert!(solution.changes[..solution.changes.len() - 1].iter().all(|c| c.1 >= tolerance), "stops at the first");
    assert!(2.0 * solution.horizon <= 30.0, "converged at {} s", solution.horizon);
    Zip::from(&solution.values).and(&problem.target).for_each(|&v, &g| assert!(v <= g, "{v} > {g}"));
    // Each slice of the tube is at least the converged value (the tube only grows).
    for slice in solution.tube.axis_iter(Axis(0)) {
        Zip::from(&slice).and(&solution.values).for_each(|&a, &v| assert!(a >= v - 1e-6, "{a} < {v}"));
    }
    let mut longer = problem.clone();
    longer.settings.stop = cyclesafe::reach::Stop::At(30.0);
    longer.settings.slice_every = None;
    let later = longer.solve(&game, |_| ControlFlow::Continue(())).expect("solve succeeds").values;
    let risen = Zip::from(&solution.values).and(&later).fold(0usize, |n, &a, &b| n + usize::from(b > a));
    let flipped =
        Zip::from(&solution.values).and(&later).fold(0usize, |n, &a, &b| n + usize::from((a > 0.0) != (b > 0.0)));
    let moved = Zip::from(&solution.values).and(&later).fold(0.0f32, |m, &a, &b| m.max(a - b));
    eprintln!(
        "converged at {} s; on to 30 s: {flipped} of {} nodes change sign, V falls by at most {moved} m",
        solution.horizon,
        later.len()
    );
    assert_eq!(risen, 0, "the value only falls with the horizon");
    assert!(flipped * 1000 <= later.len(), "{flipped} nodes changed sign");
}

/// The nominal value function of configuration `c`, solved.
fn nominal_value(c: &Config) -> cyclesafe::reach::ValueFunction {
    let problem = cyclesafe::app::reach_problem(c);
    let game = problem.nominal_game();
    problem.solved(&problem.solve(&game, |_| ControlFlow::Continue(())).unwrap(), &game)
}
