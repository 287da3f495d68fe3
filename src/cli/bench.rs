//! `cyclesafe bench ...`: programs that print speed and memory, never timed tests.

use std::ops::ControlFlow;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::comfort::ComfortMapSource;
use crate::config::Config;
use crate::reach::sets::{Interval, Region};
use crate::reach::{Axis, GameName};

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Solver wall time, node updates per second and peak memory, with 1 and 2 threads, for
    /// the game with speed (solved until it converges) on a coarse grid (61 x 16 x 25 x 11),
    /// the default (121 x 16 x 49 x 21) and a fine one (121 x 31 x 49 x 41), and the paper's
    /// game (to its 3 s) on its default grid (121 x 121 x 33), the reference grid of the
    /// hj_reachability comparison (121 x 81 x 33) and a large one (241 x 241 x 65).
    Solver {
        /// Grids to run (comma-separated): `speed-coarse`, `speed`, `speed-fine`, `paper`,
        /// `paper-reference`, `paper-large`.
        #[arg(long, value_delimiter = ',', default_value = "speed-coarse,speed,paper,paper-reference")]
        grids: Vec<String>,
        /// Thread counts to run (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Runs per case; the fastest is reported.
        #[arg(long, default_value_t = 1)]
        repeat: usize,
        /// Solve the comfort-aware game (a box per node) instead of the nominal one, using
        /// the configured comfort map or, without one, a startled box within 8 m x 2 m.
        #[arg(long)]
        per_node: bool,
        /// Tube cases to run (comma-separated): `kept` (a slice every
        /// `reachability.<game>.slice_step`, as `precompute` solves) and `none` (only `V_T`
        /// and the times to unsafe), to measure what keeping it costs.
        #[arg(long, value_delimiter = ',', default_value = "kept")]
        tubes: Vec<String>,
    },
    /// Comfort classifications per second through ONNX Runtime (the precomputed comfort
    /// model) for several batch sizes.
    Comfort {
        /// Batch sizes (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "1,64,4096")]
        batches: Vec<usize>,
        /// Seconds per batch size.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
    /// Navigation policies: environment steps per second in DQN training (one thread, the
    /// configured network) and without learning, and recommendations per second through
    /// ONNX Runtime (the precomputed fisac19 policy) for several batch sizes.
    Policy {
        /// Training steps to time.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Batch sizes (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "1,64,4096")]
        batches: Vec<usize>,
        /// Seconds per batch size.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
    /// SPMD import throughput (rows per second, end to end: read, extract, store) and peak
    /// memory, on generated tables of the given DataFrontTargets sizes, mostly rows without
    /// cyclists as in the real release.
    Import {
        /// Approximate DataFrontTargets rows per case (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "2500000,10000000")]
        rows: Vec<u64>,
        /// Cyclist encounters per case.
        #[arg(long, default_value_t = 200)]
        encounters: usize,
        /// Scratch directory for the generated tables (removed afterwards).
        #[arg(long)]
        scratch: Option<std::path::PathBuf>,
        /// Also cases of this many malformed DataFrontTargets rows beside the encounters
        /// (comma-separated; e.g. 10000000): what memory junk takes.
        #[arg(long, value_delimiter = ',')]
        junk: Vec<u64>,
    },
    /// Scenes in-process, one thread (docs/model.md section 5a): scene values and the
    /// filter's scene decisions per second for scenes of 1, 2 and 4 cyclists, next to single
    /// value queries and single decisions (the precomputed nominal value function).
    Scenes {
        /// Seconds per case.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
}

/// Peak resident memory of this process [bytes], from `/proc/self/status` (Linux).
pub(crate) fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Resets the peak-memory mark so the next reading covers only what follows (Linux).
pub(crate) fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The configuration of benchmark grid `name`: the game and grid it names, the rest of
/// `base`.
fn grid_for(name: &str, base: &Config) -> Result<Config> {
    let mut c = base.clone();
    let defaults = Config::defaults().reachability;
    let refine = |a: Axis| Axis { nodes: 2 * a.nodes - 1, ..a };
    let coarsen = |a: Axis| Axis { nodes: a.nodes.div_ceil(2), ..a };
    let r = &mut c.reachability;
    match name {
        "speed-coarse" | "speed" | "speed-fine" => {
            r.game = GameName::Speed4d;
            let d = defaults.speed.grid;
            let g = &mut r.speed.grid;
            *g = d;
            if name == "speed-coarse" {
                (g.dx, g.dy, g.v) = (coarsen(d.dx), coarsen(d.dy), coarsen(d.v));
            } else if name == "speed-fine" {
                (g.vc, g.v) = (refine(d.vc), refine(d.v));
            }
        }
        "paper" | "paper-reference" | "paper-large" => {
            r.game = GameName::Paper3d;
            let d = defaults.paper.grid;
            let g = &mut r.paper.grid;
            *g = d;
            if name == "paper-reference" {
                g.dv = Axis { min: -10.0, max: 10.0, nodes: 81 };
            } else if name == "paper-large" {
                (g.dx, g.dv, g.dy) = (refine(d.dx), refine(d.dv), refine(d.dy));
            }
        }
        other => anyhow::bail!(
            "unknown grid `{other}`; use speed-coarse, speed, speed-fine, paper, paper-reference or paper-large"
        ),
    }
    c.validate()?;
    Ok(c)
}

/// Runs `cyclesafe bench ...`.
pub fn run(ctx: &crate::app::Context, cmd: &BenchCommand) -> Result<()> {
    let config = ctx.config();
    match cmd {
        BenchCommand::Import { rows, encounters, scratch, junk } => {
            bench_import(ctx, rows, junk, *encounters, scratch.as_deref())
        }
        BenchCommand::Comfort { batches, seconds } => bench_comfort(config, batches, *seconds),
        BenchCommand::Scenes { seconds } => bench_scenes(config, *seconds),
        BenchCommand::Policy { steps, batches, seconds } => bench_policy(ctx, *steps, batches, *seconds),
        BenchCommand::Solver { grids, threads, repeat, per_node, tubes } => {
            for t in tubes {
                if !matches!(t.as_str(), "kept" | "none") {
                    anyhow::bail!("--tubes: unknown case `{t}`; use kept or none");
                }
            }
            let cpu = std::fs::read_to_string("/proc/cpuinfo")
                .ok()
                .and_then(|s| {
                    s.lines()
                        .find(|l| l.starts_with("model name"))
                        .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
                })
                .unwrap_or_else(|| "unknown CPU".into());
            println!(
                "solver benchmark: {cpu}, {} logical CPUs",
                std::thread::available_parallelism().map_or(0, |n| n.get())
            );
            println!(
                "scheme {:?} + {:?}, CFL {}, {} cyclist, {} kernel; one update = one node through one full time step",
                config.reachability.spatial_scheme,
                config.reachability.time_scheme,
                config.reachability.cfl,
                if *per_node { "per-node (comfort) box" } else { "uniform (nominal) box" },
                crate::cpu::kernel_instruction_set()
            );
            println!(
                "the game with speed runs until it converges (tolerance {} m, at most {} s), the paper's to {} s",
                config.reachability.speed.tolerance,
                config.reachability.speed.horizon,
                config.reachability.paper.horizon
            );
            println!();
            println!(
                "| grid | nodes | tube | horizon [s] | steps | threads | wall time [s] | node updates/s | peak RSS [MiB] | stored [MiB] |"
            );
            println!("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|");
            for name in grids {
                let mut c = grid_for(name, config)?;
                if *per_node && c.comfort.map == ComfortMapSource::None {
                    c.comfort.map = ComfortMapSource::Boxes;
                    c.comfort.discomfort_boxes =
                        vec![Region { bounds: [Some(Interval::new(-8.0, 8.0)), None, Some(Interval::new(-2.0, 2.0))] }];
                }
                let mut problem = crate::app::reach_problem(&c);
                let game = if *per_node {
                    problem
                        .game(crate::app::configured_comfort_field(&c, &problem).context("no comfort map configured")?)
                } else {
                    problem.nominal_game()
                };
                let shape = problem.grid.shape().iter().map(usize::to_string).collect::<Vec<_>>().join("x");
                for tube in tubes {
                    problem.settings.slice_every = (tube == "kept").then_some(c.reachability.slice_step());
                    for &t in threads {
                        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build()?;
                        let mut best: Option<(Duration, usize, usize, f64, Option<bool>)> = None;
                        reset_peak_rss();
                        for _ in 0..(*repeat).max(1) {
                            let solution = pool.install(|| problem.solve(&game, |_| ControlFlow::Continue(())))?;
                            if best.is_none_or(|(w, ..)| solution.wall_time < w) {
                                best = Some((
                                    solution.wall_time,
                                    solution.steps,
                                    solution.slice_horizons.len(),
                                    solution.horizon,
                                    solution.converged,
                                ));
                            }
                        }
                        let (wall, steps, slices, horizon, converged) = best.expect("at least one run");
                        let updates = problem.grid.len() as f64 * steps as f64 / wall.as_secs_f64();
                        let peak = peak_rss_bytes().map_or("n/a".into(), |b| format!("{:.0}", b as f64 / 1048576.0));
                        // The value function's arrays as stored, float32: V_T, the times to
                        // unsafe and the tube's slices.
                        let stored = problem.grid.len() as f64 * 4.0 * (2 + slices) as f64;
                        let settled = match converged {
                            Some(true) => " (converged)",
                            Some(false) => " (NOT converged)",
                            None => "",
                        };
                        println!(
                            "| {name} {shape} | {} | {tube} ({slices} slices) | {horizon}{settled} | {steps} | {t} | {:.3} | {:.3e} | {peak} | {:.1} |",
                            problem.grid.len(),
                            wall.as_secs_f64(),
                            updates,
                            stored / 1048576.0
                        );
                    }
                }
            }
            Ok(())
        }
    }
}

fn bench_import(
    ctx: &crate::app::Context,
    sizes: &[u64],
    junk: &[u64],
    encounters: usize,
    scratch: Option<&std::path::Path>,
) -> Result<()> {
    let config = ctx.config();
    use crate::data::{spmd, synthetic};
    use crate::store::{Store, events};
    let base = scratch.map_or_else(|| std::env::temp_dir().join("cyclesafe-bench-import"), |p| p.to_owned());
    println!("import benchmark: {encounters} cyclist encounters per case, the rest rows without cyclists");
    println!();
    println!(
        "| DataFrontTargets rows | malformed | all rows | input [MiB] | read + extract [s] | store [s] | rows/s end to end | peak RSS [MiB] |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    let cases = sizes.iter().map(|&n| (n, 0)).chain(junk.iter().map(|&n| (0, n)));
    for (target, junk) in cases {
        let dir = base.join(format!("rows-{target}-junk-{junk}"));
        let _ = std::fs::remove_dir_all(&dir);
        // Two other targets per background frame.
        let background = (target as f64 / 2.0 / 10.0 / encounters as f64).max(0.0);
        let mut report = synthetic::generate_with_background(
            &dir,
            &crate::data::GeneratorConfig::plain(encounters, 1),
            background,
            |_| {},
        )
        .with_context(|| format!("generating {}", dir.display()))?;
        if junk > 0 {
            append_junk(&dir.join("DataFrontTargets.csv"), junk)?;
            report.rows[0] += junk;
        }
        let bytes: u64 = ["DataFrontTargets.csv", "DataWsu.csv", "DataLane.csv"]
            .iter()
            .filter_map(|f| std::fs::metadata(dir.join(f)).ok())
            .map(|m| m.len())
            .sum();
        reset_peak_rss();
        let start = std::time::Instant::now();
        let (found, imported) = spmd::read_spmd_dir(&dir, &config.data, &spmd::plain_open, &|_, _, _, _| {})?;
        let read = start.elapsed();
        let store_path = dir.join("bench.sqlite");
        // A fresh store per case (what is measured), not the context's.
        ctx.block_on(async {
            let store = Store::open(&crate::store::StoreUrl::Sqlite(store_path.clone())).await?;
            let dataset = events::NewDataset::from_report("synthetic", &dir, &imported, serde_json::json!({}));
            let split = events::SplitSettings {
                seed: 1,
                test_events: 60,
                validation_fraction: 0.15,
                scenes: config.data.scenes,
            };
            events::import(&store, &dataset, &found, split).await?;
            store.close().await;
            anyhow::Ok(())
        })?;
        let total = start.elapsed();
        let all_rows: u64 = imported.rows.iter().sum();
        let peak = peak_rss_bytes().map_or("n/a".into(), |b| format!("{:.0}", b as f64 / 1048576.0));
        println!(
            "| {} | {} | {all_rows} | {:.0} | {:.2} | {:.2} | {:.3e} | {peak} |",
            report.rows[0],
            imported.malformed_rows,
            bytes as f64 / 1048576.0,
            read.as_secs_f64(),
            (total - read).as_secs_f64(),
            all_rows as f64 / total.as_secs_f64()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// Appends `rows` rows of the header's width whose every field is junk.
fn append_junk(path: &std::path::Path, rows: u64) -> Result<()> {
    use std::io::{BufRead as _, Write as _};
    let mut header = String::new();
    std::io::BufReader::new(std::fs::File::open(path)?).read_line(&mut header)?;
    let line = format!("{}\r\n", vec!["junk"; header.split(',').count()].join(","));
    let mut out = std::io::BufWriter::new(std::fs::OpenOptions::new().append(true).open(path)?);
    for _ in 0..rows {
        out.write_all(line.as_bytes())?;
    }
    Ok(out.flush()?)
}

fn bench_comfort(config: &Config, batches: &[usize], seconds: f64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let (model, _) = crate::artifact::load_comfort_model(config.artifacts_dir(), config)
        .context("the benchmark runs the precomputed comfort model")?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let rows: Vec<[f32; 4]> = (0..8192)
        .map(|_| {
            [
                rng.random_range(-20.0..40.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(-4.0..4.0),
                rng.random_range(-3.0..1.5),
            ]
        })
        .collect();
    println!("comfort classification through ONNX Runtime (one intra-op thread, one caller)");
    println!();
    batch_throughput("classifications/s", batches, seconds, 8192, |off, b| {
        std::hint::black_box(model.classify(&rows[off..off + b])?);
        Ok(())
    })?;
    Ok(())
}

/// Calls `run(offset, batch)` for `seconds` per batch size and prints a Markdown table of
/// calls, latency and items per second; offsets stay within `pool` items.
fn batch_throughput(
    unit: &str,
    batches: &[usize],
    seconds: f64,
    pool: usize,
    mut run: impl FnMut(usize, usize) -> Result<()>,
) -> Result<()> {
    println!("| batch | calls | mean latency per call [us] | {unit} |");
    println!("|---:|---:|---:|---:|");
    for &b in batches {
        anyhow::ensure!((1..=pool).contains(&b), "batch sizes must be in [1, {pool}]");
        run(0, b)?; // warm-up
        let start = std::time::Instant::now();
        let mut calls = 0usize;
        while start.elapsed().as_secs_f64() < seconds {
            run((calls * 97) % (pool - b + 1), b)?;
            calls += 1;
        }
        let secs = start.elapsed().as_secs_f64();
        println!("| {b} | {calls} | {:.1} | {:.3e} |", secs / calls as f64 * 1e6, (calls * b) as f64 / secs);
    }
    Ok(())
}

fn bench_policy(ctx: &crate::app::Context, steps: usize, batches: &[usize], seconds: f64) -> Result<()> {
    let config = ctx.config();
    use ndarray::Array2;
    use rand::{Rng, SeedableRng};

    use crate::nav::dqn::{TrainingInput, train};
    use crate::nav::{Episode, NavSettings, OBSERVATION, QFunction};
    let nominal = crate::app::ValueFunctions::load(config)?.nominal.value;
    let splits = ctx.splits()?;
    let nav = NavSettings::from_config(config);
    let train_set = crate::app::scenarios(&splits[0], &nav);
    let validation = crate::app::scenarios(&splits[1], &nav);
    anyhow::ensure!(
        !train_set.is_empty() && !validation.is_empty(),
        "no events in the store; run `cyclesafe data ensure`"
    );
    // The simulator alone: random actions.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let start = std::time::Instant::now();
    let mut done = 0usize;
    while done < 200_000 {
        let mut ep = Episode::new(&train_set[done % train_set.len()], &nav, &nominal);
        while ep.ending().is_none() {
            let _ = std::hint::black_box(ep.raw_observation().normalised());
            ep.step(nav.actions.get(rng.random_range(0..nav.actions.len())));
            done += 1;
        }
    }
    let sim = done as f64 / start.elapsed().as_secs_f64();
    // The default learner, and the one the project started with (plain DQN: the algorithm
    // of the candle-based trainer this one replaced).
    let start = config.with_overrides(super::study::LEARNER_START)?;
    let mut rates = Vec::new();
    for (what, c) in [
        ("default learner (Double DQN, Huber, 3-step, target averaging)", config),
        ("starting learner (plain DQN, MSE)", &start),
    ] {
        let mut dqn = c.dqn.clone();
        dqn.max_steps = steps;
        dqn.eval_every = steps; // one validation pass at the end, as at every evaluation
        dqn.learning_starts = dqn.learning_starts.min(steps / 4);
        let input = TrainingInput { train: &train_set, validation: &validation, value: &nominal, nav: &nav, dqn: &dqn };
        let trained = train(&input, |_| std::ops::ControlFlow::Continue(()))?;
        rates.push((what, trained.summary.env_steps, trained.summary.env_steps_per_s));
    }
    let hidden: Vec<String> = config.dqn.hidden.iter().map(usize::to_string).collect();
    println!(
        "navigation environment and DQN training (one thread; network {OBSERVATION}-{}-{})",
        hidden.join("-"),
        nav.actions.len()
    );
    println!();
    println!("| what | steps | environment steps/s |");
    println!("|---|---:|---:|");
    println!("| simulator only (random actions, reward with V lookups) | {done} | {sim:.0} |");
    for (what, n, rate) in rates {
        println!(
            "| DQN training, {what}: action selection, replay, a batch-{} Adam update per step, one validation pass | {n} | {rate:.0} |",
            config.dqn.batch_size
        );
    }
    println!();
    let dir = config.artifacts_dir();
    let sha = crate::app::value_sha(config, crate::nav::PolicyName::Fisac19)?;
    let policy = crate::artifact::policy_artifact::load_policy(
        dir,
        crate::nav::PolicyId { name: crate::nav::PolicyName::Fisac19, seed: config.dqn.seed },
        config,
        &sha,
        None,
    )
    .context("the benchmark runs the precomputed fisac19 policy")?;
    let pool = 8192;
    let obs = Array2::from_shape_fn((pool, OBSERVATION), |_| rng.random_range(-2.0f32..2.0));
    println!(
        "recommendations through ONNX Runtime (fisac19 Q-network, one intra-op thread, one caller; greedy action included)"
    );
    println!();
    batch_throughput("recommendations/s", batches, seconds, pool, |off, b| {
        let q = policy.q.q_values(obs.slice(ndarray::s![off..off + b, ..]))?;
        std::hint::black_box(
            q.rows().into_iter().map(|r| crate::nav::policy::greedy(r.as_slice().unwrap_or(&[]))).sum::<usize>(),
        );
        Ok(())
    })?;
    Ok(())
}

/// Calls `f` for about `seconds` and returns the calls per second.
fn rate(seconds: f64, mut f: impl FnMut(usize)) -> f64 {
    let start = std::time::Instant::now();
    let mut n = 0usize;
    while n < 16 || start.elapsed().as_secs_f64() < seconds {
        f(n);
        n += 1;
    }
    n as f64 / start.elapsed().as_secs_f64()
}

/// `cyclesafe bench scenes`.
fn bench_scenes(config: &Config, seconds: f64) -> Result<()> {
    use crate::app::scenes::value_scene;
    use crate::nav::NavSettings;
    use crate::nav::env::RawObservation;
    use crate::reach::Encounter;
    anyhow::ensure!(seconds.is_finite() && seconds > 0.0, "--seconds must be positive, got {seconds}");
    let vf = crate::app::ValueFunctions::load(config)?.nominal.value;
    let nav = NavSettings::from_config(config);
    let filter = crate::app::recommend::safety_filter(config, &nav, &vf)?;
    // Cyclists spread ahead of and beside a vehicle at 11 m/s, as the wrk script's scenes.
    let cyclist = |i: usize| [12.0 + 6.0 * i as f64, -6.0, 0.4 - 0.8 * i as f64];
    let observation = |[dx, dv, dy]: [f64; 3]| RawObservation {
        dx,
        dv,
        dy,
        speed: 11.0,
        lane_left: 1.7,
        lane_right: 1.7,
        goal_distance: 60.0,
        yaw: 0.0,
    };
    let one = Encounter::with_speed(cyclist(0), 11.0);
    let single = rate(seconds, |_| {
        std::hint::black_box(vf.query_timed(&one, None).ok());
    });
    let decide = rate(seconds, |_| {
        std::hint::black_box(filter.decide(&observation(cyclist(0)), nav.actions.get(0), &nav.actions));
    });
    println!("scenes in-process, one thread, V_nominal, the vehicle at 11 m/s");
    println!("single value queries (the first cyclist's state): {single:.0}/s; single filter decisions: {decide:.0}/s");
    println!();
    println!(
        "| cyclists k | scene values/s | single values of its cyclists/s | scene over single | goal 1 / (1.2 k) | with the conflict flag/s | scene decisions/s | of single decisions | 1 / k |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for k in [1usize, 2, 4] {
        let states: Vec<Encounter> = (0..k).map(|i| Encounter::with_speed(cyclist(i), 11.0)).collect();
        let values = rate(seconds, |_| {
            std::hint::black_box(value_scene(config, &vf, &states, None, false).ok());
        });
        // Single values of the same states in turn: a state's cost depends on where it lies
        // (its time to unsafe), so the scene is compared with its own cyclists queried alone.
        let alone = rate(seconds, |n| {
            std::hint::black_box(vf.query_timed(&states[n % k], None).ok());
        });
        let flagged = rate(seconds / 4.0, |_| {
            std::hint::black_box(value_scene(config, &vf, &states, None, true).ok());
        });
        let scene: Vec<RawObservation> = (0..k).map(|i| observation(cyclist(i))).collect();
        let decisions = rate(seconds, |_| {
            std::hint::black_box(filter.decide_scene(&scene, nav.actions.get(0), &nav.actions));
        });
        println!(
            "| {k} | {values:.0} | {alone:.0} | {:.3} | {:.3} | {flagged:.0} | {decisions:.0} | {:.3} | {:.3} |",
            values / alone,
            1.0 / (1.2 * k as f64),
            decisions / decide,
            1.0 / k as f64
        );
    }
    println!();
    println!("(the conflict flag, asked for, is one filter decision over the scene)");
    Ok(())
}
