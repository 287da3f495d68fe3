//! The SPMD importer, the synthetic generator and the store, on real sample rows, on
//! generated tables and on broken ones.

use std::io::Write;
use std::path::{Path, PathBuf};

use cyclesafe::config::Config;
use cyclesafe::data::event::DropReason;
use cyclesafe::data::scene::{self, SceneKind, SceneRule};
use cyclesafe::data::spmd::{self, ImportReport, TableError};
use cyclesafe::data::synthetic;
use cyclesafe::data::{GeneratorConfig, TransversalSign};
use cyclesafe::store::events::{self, ImportOutcome, NewDataset, SplitSettings};
use cyclesafe::store::splits::Split;
use cyclesafe::store::{Store, stats};

fn config() -> Config {
    Config::quick()
}

fn sample_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/spmd-sample")
}

fn read(dir: &Path, config: &Config) -> Result<(Vec<cyclesafe::data::event::CyclistEvent>, ImportReport), TableError> {
    spmd::read_spmd_dir(dir, &config.data, &cyclesafe::data::spmd::plain_open, &|_, _, _, _| {})
}

fn generated(events: usize, seed: u64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    synthetic::generate(dir.path(), &GeneratorConfig::plain(events, seed), |_| {}).unwrap();
    dir
}

async fn store_in(dir: &Path) -> Store {
    Store::open(&cyclesafe::store::StoreUrl::Sqlite(dir.join("store.sqlite"))).await.unwrap()
}

fn dataset(report: &ImportReport, path: &Path) -> NewDataset {
    NewDataset {
        source: "synthetic",
        path: path.display().to_string(),
        content_sha256: report.content_sha256.clone(),
        parameters: serde_json::json!({}),
        rows: report.rows,
        malformed_rows: report.malformed_rows,
    }
}

const SPLITS: SplitSettings = SplitSettings {
    seed: 1,
    test_events: 10,
    validation_fraction: 0.2,
    scenes: SceneRule { gap: 1.0, window: 60.0, max_cyclists: 8 },
};

#[test]
fn real_sample_rows_import_with_no_events_and_no_error() {
    let (events, report) = read(&sample_dir(), &config()).expect("the real SPMD rows are readable");
    assert_eq!(report.rows, [19, 19, 19], "{report:?}");
    assert_eq!(report.malformed_rows, 0, "{report:?}");
    assert_eq!(report.bicycle_rows, 0);
    assert!(events.is_empty());
}

#[test]
fn generated_tables_round_trip_through_the_importer() {
    let dir = generated(150, 11);
    let (events, report) = read(dir.path(), &config()).unwrap();
    assert_eq!(report.malformed_rows, 0);
    assert_eq!(report.events_found, 150, "one event per generated encounter, despite reused obstacle ids");
    assert_eq!(report.events_kept + report.dropped.iter().sum::<usize>(), 150);
    for (i, reason) in DropReason::ALL.iter().enumerate() {
        assert!(report.dropped[i] > 0, "some events are dropped by {reason:?}: {report:?}");
    }
    let kept: Vec<_> = events.iter().filter(|e| e.dropped_by.is_none()).collect();
    assert!(kept.len() > 100);
    for e in &kept {
        let s = e.summary();
        assert!(s.max_range_m <= 50.0 && s.duration_s >= 1.0);
        // Speeds in m/s from SpeedWsu in km/h: arterial hosts, bicycle-speed cyclists.
        let host = s.mean_host_speed.unwrap();
        assert!((1.0..25.0).contains(&host), "host speed {host}");
        let cyclist = s.mean_cyclist_speed.unwrap();
        assert!((0.0..12.0).contains(&cyclist), "cyclist speed {cyclist}");
        for x in &e.samples {
            assert!(x.cyclist_accel.abs() < 8.0, "derived cyclist acceleration {}", x.cyclist_accel);
        }
    }
    // Default sign convention: Transversal is right-positive, so cyclists riding on the
    // right of the car have negative dy.
    let mean_dy: f64 = kept.iter().flat_map(|e| e.samples.iter().map(|x| x.dy)).sum::<f64>()
        / kept.iter().map(|e| e.samples.len()).sum::<usize>() as f64;
    assert!(mean_dy < 0.0, "{mean_dy}");
}

#[test]
fn generated_scenes_are_grouped_and_recognised_by_the_importer() {
    // Every pass and hold-back encounter a scene of several cyclists, drawn evenly from the
    // four kinds.
    let dir = tempfile::tempdir().unwrap();
    let generator = GeneratorConfig { events: 400, seed: 13, scene_share: 1.0 };
    let made = synthetic::generate(dir.path(), &generator, |_| {}).unwrap();
    let (events, report) = read(dir.path(), &config()).unwrap();
    assert_eq!(report.malformed_rows, 0);
    assert_eq!(report.events_found, made.tracks, "one event per generated track: {made:?}");
    let scenes = scene::group(&events, &SPLITS.scenes);
    let mut found = [0usize; 5];
    let mut confusion = [[0usize; 5]; 5];
    for members in &scenes {
        let members: Vec<_> = members.iter().map(|&i| &events[i]).collect();
        let kind = scene::classify(&members);
        found[kind as usize] += 1;
        let e = members[0];
        let truth =
            made.truth.iter().find(|t| (t.0, t.1) == (e.device, e.trip) && (t.2..t.3).contains(&e.start_time_cs));
        confusion[truth.unwrap().4 as usize][kind as usize] += 1;
    }
    // Each encounter is one scene: the grouping rule neither splits nor merges them.
    assert_eq!(scenes.len(), made.scenes.iter().sum::<usize>());
    assert_eq!(found.iter().sum::<usize>(), scenes.len());
    // The importer's kind is the generator's for (at least 95 % of) the scenes of each kind.
    for (k, kind) in SceneKind::ALL.iter().enumerate() {
        let generated = confusion[k].iter().sum::<usize>();
        assert!(generated > 40, "{kind:?}: {generated} scenes");
        assert!(confusion[k][k] * 100 >= 95 * generated, "{kind:?}: recognised as {:?}", confusion[k]);
    }
}

#[test]
fn generator_is_deterministic_for_a_seed() {
    let a = generated(20, 5);
    let b = generated(20, 5);
    let c = generated(20, 6);
    for name in ["DataFrontTargets.csv", "DataWsu.csv", "DataLane.csv"] {
        let read = |d: &tempfile::TempDir| std::fs::read(d.path().join(name)).unwrap();
        assert_eq!(read(&a), read(&b), "{name}");
        assert_ne!(read(&a), read(&c), "{name}");
    }
}

#[test]
fn generator_writes_the_real_format() {
    let dir = generated(10, 3);
    for (name, header) in [
        ("DataFrontTargets.csv", synthetic::FRONT_HEADER.join(",")),
        ("DataWsu.csv", synthetic::WSU_HEADER.join(",")),
        ("DataLane.csv", synthetic::LANE_HEADER.join(",")),
    ] {
        let text = std::fs::read_to_string(dir.path().join(name)).unwrap();
        let real = std::fs::read_to_string(sample_dir().join(name)).unwrap();
        let first = |t: &str| t.lines().next().unwrap().trim_start_matches('\u{feff}').trim_end().to_string();
        assert_eq!(first(&text), first(&real), "{name}: same columns in the same order as the real table");
        assert_eq!(first(&text), header);
        assert!(text.contains("\r\n"), "{name}: CRLF line ends");
    }
    let front = std::fs::read_to_string(dir.path().join("DataFrontTargets.csv")).unwrap();
    for line in front.lines().skip(1).take(200) {
        let f: Vec<&str> = line.split(',').collect();
        for col in [5, 6, 7] {
            let v: f64 = f[col].parse().unwrap();
            assert!(((v * 144.0) - (v * 144.0).round()).abs() < 1e-3, "{line}: column {col} off the 1/144 grid");
        }
    }
}

#[test]
fn tracks_split_at_time_gaps_when_the_camera_reuses_an_obstacle_id() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut front =
        String::from("Device,Trip,Time,TargetId,ObstacleId,Range,Rangerate,Transversal,TargetType,Status,CIPV\r\n");
    let mut wsu = synthetic::WSU_HEADER.join(",") + "\r\n";
    let mut lane = synthetic::LANE_HEADER.join(",") + "\r\n";
    // Two passes of obstacle 7 separated by 2 s; 40000 cs exceeds a 16-bit Time.
    for (start, n) in [(40_000i64, 15), (40_000 + 150 + 200, 20)] {
        for k in 0..n {
            let time = start + 10 * k;
            let range = 20.0 - 0.5 * k as f64;
            front += &format!("10101,3,{time},1,7,{range},-5.0,1.5,4,3,0\r\n");
        }
    }
    for time in (39_800..41_000).step_by(10) {
        wsu += &format!(
            "10101,3,{time},1,0,42.0,-83.0,180.0,90.0,10.0,1.0,1.7,1,0,1,0.0,36.0,0.0,0.0,0,0.5,5,0,0,0,0.0,0.0\r\n"
        );
        lane += &format!("10101,3,{time},-1.5,2.0,0.0,3,3\r\n");
    }
    std::fs::write(d.join("DataFrontTargets.csv"), front).unwrap();
    std::fs::write(d.join("DataWsu.csv"), wsu).unwrap();
    std::fs::write(d.join("DataLane.csv"), lane).unwrap();
    let (events, report) = read(d, &config()).unwrap();
    assert_eq!(report.events_found, 2, "{report:?}");
    assert_eq!(events[0].start_time_cs, 40_000);
    assert_eq!(events[1].start_time_cs, 40_350);
    let e = &events[1];
    // SpeedWsu 36 km/h is 10 m/s; Transversal 1.5 m right-positive is dy = -1.5 m.
    assert!((e.samples[0].host_speed - 10.0).abs() < 1e-9);
    assert!((e.samples[0].dy + 1.5).abs() < 1e-9);
    // Range rate constant and AxWsu 0.5: the cyclist accelerates with the host.
    for x in &e.samples {
        assert!((x.cyclist_accel - 0.5).abs() < 1e-6, "{}", x.cyclist_accel);
    }
    // Host 0.25 m left of the lane centre: the lines are 1.5 m left and 2.0 m right.
    assert!((e.samples[0].host_y - 0.25).abs() < 1e-9);
    assert_eq!((e.samples[0].lane_left, e.samples[0].lane_right), (Some(1.5), Some(2.0)));
    assert!((e.samples[10].host_x - 10.0).abs() < 1e-9, "1 s at 10 m/s");
    // The other sign convention flips dy.
    let mut left = config();
    left.data.transversal_sign = TransversalSign::LeftPositive;
    let (events, _) = read(d, &left).unwrap();
    assert!((events[1].samples[0].dy - 1.5).abs() < 1e-9);
}

#[test]
fn header_case_and_compressed_forms_read_the_same() {
    let dir = generated(30, 2);
    let (plain, report) = read(dir.path(), &config()).unwrap();
    // Another release spells `RangeRate`; columns are matched by name, case-insensitively.
    let front_path = dir.path().join("DataFrontTargets.csv");
    let text = std::fs::read_to_string(&front_path).unwrap().replacen("Rangerate", "RangeRate", 1);
    std::fs::write(&front_path, &text).unwrap();
    let (renamed, _) = read(dir.path(), &config()).unwrap();
    assert_eq!(plain, renamed);
    // .csv.gz and .csv.zip forms of the same tables.
    let gz = tempfile::tempdir().unwrap();
    let zip = tempfile::tempdir().unwrap();
    for name in ["DataFrontTargets", "DataWsu", "DataLane"] {
        let bytes = std::fs::read(dir.path().join(format!("{name}.csv"))).unwrap();
        let mut enc = flate2::write::GzEncoder::new(
            std::fs::File::create(gz.path().join(format!("{name}.csv.gz"))).unwrap(),
            flate2::Compression::fast(),
        );
        enc.write_all(&bytes).unwrap();
        enc.finish().unwrap();
        let mut z = zip::ZipWriter::new(std::fs::File::create(zip.path().join(format!("{name}.csv.zip"))).unwrap());
        z.start_file(format!("{name}.csv"), zip::write::SimpleFileOptions::default()).unwrap();
        z.write_all(&bytes).unwrap();
        z.finish().unwrap();
    }
    let (from_gz, gz_report) = read(gz.path(), &config()).unwrap();
    let (from_zip, zip_report) = read(zip.path(), &config()).unwrap();
    assert_eq!(from_gz, renamed);
    assert_eq!(from_zip, renamed);
    // The content hash is over the tables' text, so the forms are the same data.
    assert_eq!(gz_report.content_sha256, zip_report.content_sha256);
    assert_ne!(report.content_sha256, gz_report.content_sha256, "the header was renamed in between");
}

#[test]
fn a_file_that_is_not_an_spmd_table_is_rejected_naming_the_columns() {
    let dir = generated(5, 1);
    let path = dir.path().join("DataLane.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let broken = text.replacen("LaneDistanceRight", "Foo", 1).replacen("LaneQualityLeft", "Bar", 1);
    std::fs::write(&path, broken).unwrap();
    let err = read(dir.path(), &config()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, TableError::MissingColumns { .. }), "{msg}");
    assert!(
        msg.contains("LaneDistanceRight") && msg.contains("LaneQualityLeft") && msg.contains("DataLane.csv"),
        "{msg}"
    );

    std::fs::remove_file(&path).unwrap();
    let err = read(dir.path(), &config()).unwrap_err();
    assert!(matches!(err, TableError::NotFound { .. }), "{err}");
}

#[test]
fn malformed_rows_are_counted_with_file_and_line() {
    let dir = generated(20, 4);
    let path = dir.path().join("DataFrontTargets.csv");
    let mut lines: Vec<String> = std::fs::read_to_string(&path).unwrap().split("\r\n").map(String::from).collect();
    lines[5] = "10101,21,123,1,3,not-a-number,0.0,0.0,4,3,0".into();
    lines[9] = "10101,21,133,1".into();
    std::fs::write(&path, lines.join("\r\n")).unwrap();
    let (_, report) = read(dir.path(), &config()).unwrap();
    assert_eq!(report.malformed_rows, 2, "{report:?}");
    let lines_reported: Vec<u64> = report.malformed_examples.iter().map(|m| m.1).collect();
    assert_eq!(lines_reported, vec![6, 10]);
    assert!(report.malformed_examples[0].0.ends_with("DataFrontTargets.csv"));
    assert!(report.malformed_examples[0].2.contains("Range"), "{:?}", report.malformed_examples[0]);
}

#[tokio::test]
async fn import_is_atomic_idempotent_and_splits_deterministically() {
    let work = tempfile::tempdir().unwrap();
    let store = store_in(work.path()).await;
    let dir = generated(120, 9);
    let (found, report) = read(dir.path(), &config()).unwrap();
    let outcome = events::import(&store, &dataset(&report, dir.path()), &found, SPLITS).await.unwrap();
    assert_eq!(outcome, ImportOutcome::Imported { dataset_id: 1, inserted: 120, duplicates: 0 });
    // The same data again: nothing changes.
    let again = events::import(&store, &dataset(&report, dir.path()), &found, SPLITS).await.unwrap();
    assert_eq!(again, ImportOutcome::AlreadyImported { dataset_id: 1 });
    assert_eq!(events::count(&store).await.unwrap(), 120);
    // The same events under another dataset hash are not duplicated.
    let mut other = dataset(&report, dir.path());
    other.content_sha256 = "another".into();
    let third = events::import(&store, &other, &found, SPLITS).await.unwrap();
    assert_eq!(third, ImportOutcome::Imported { dataset_id: 2, inserted: 0, duplicates: 120 });

    let s = stats::stats(&store).await.unwrap();
    assert_eq!(s.by_status[0] as usize, report.events_kept);
    assert_eq!(s.per_split[2], 10);
    assert_eq!(s.per_split.iter().sum::<i64>() as usize, report.events_kept);
    let test = events::load_split(&store, Split::Test).await.unwrap();
    assert_eq!(test.len(), 10);
    assert!(test.iter().all(|e| !e.event.samples.is_empty() && e.split == Some(Split::Test)));
    let stored = events::get(&store, test[0].id).await.unwrap().unwrap();
    let original = found.iter().find(|e| e.start_time_cs == stored.event.start_time_cs && e.trip == stored.event.trip);
    assert_eq!(Some(&stored.event), original, "samples survive the store unchanged");
    assert!(events::get(&store, 999_999).await.unwrap().is_none());

    // A broken import leaves the stored data as it was.
    let broken = generated(10, 10);
    let lane = broken.path().join("DataLane.csv");
    std::fs::write(&lane, "Device,Trip,Time\r\n1,1,0\r\n").unwrap();
    assert!(read(broken.path(), &config()).is_err());
    assert_eq!(events::count(&store).await.unwrap(), 120);
    store.close().await;

    // Splits are the same in a fresh store with the same data and seed.
    let work2 = tempfile::tempdir().unwrap();
    let store2 = store_in(work2.path()).await;
    events::import(&store2, &dataset(&report, dir.path()), &found, SPLITS).await.unwrap();
    let test2 = events::load_split(&store2, Split::Test).await.unwrap();
    let keys = |v: &[events::StoredEvent]| -> Vec<(i64, i64)> {
        v.iter().map(|e| (e.event.trip, e.event.start_time_cs)).collect()
    };
    assert_eq!(keys(&test), keys(&test2));
    store2.close().await;
}

#[tokio::test]
async fn reopening_the_store_keeps_the_data() {
    let work = tempfile::tempdir().unwrap();
    let dir = generated(15, 12);
    let (found, report) = read(dir.path(), &config()).unwrap();
    {
        let store = store_in(work.path()).await;
        events::import(&store, &dataset(&report, dir.path()), &found, SPLITS).await.unwrap();
        store.close().await;
    }
    let store = store_in(work.path()).await;
    assert_eq!(events::count(&store).await.unwrap(), 15);
    store.close().await;
}

/// Migration 0004 rebuilds `evaluation_results` (one row per seed, scores as JSON): rows of
/// runs stored before it keep their numbers, as the run's one score, with the seed of the
/// run's configuration (and none for the human driver).
#[tokio::test]
async fn evaluation_rows_stored_before_the_seeds_migration_keep_their_numbers() {
    use sqlx::{Connection, Executor, Row};
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite://{}?mode=rwc", dir.path().join("old.sqlite").display());
    let mut conn = sqlx::SqliteConnection::connect(&url).await.unwrap();
    for sql in [
        include_str!("../migrations/sqlite/0001_store.sql"),
        include_str!("../migrations/sqlite/0002_job_results.sql"),
        include_str!("../migrations/sqlite/0003_evaluation_details.sql"),
    ] {
        conn.execute(sql).await.unwrap();
    }
    // (No events are stored here: the rows' event ids are not checked.)
    conn.execute("PRAGMA foreign_keys = OFF").await.unwrap();
    conn.execute(
        r#"INSERT INTO evaluation_runs (id, config, scored_by, summary) VALUES (1, '{"dqn": {"seed": 21}}', 'comfort', '{}');
           INSERT INTO evaluation_results (run_id, event_id, policy, safety_factor, unsafe_steps, steps, time_to_goal_s,
               collisions, goal_reached, filter_interventions, trajectory, ending, time_counted_s, outside_steps)
           VALUES (1, 7, 'human', 2.5, 3, 40, 4.0, 0, 1, 0, '[[0,0,0,1,1,2.5]]', 'goal', 4.0, 2),
                  (1, 7, 'ours', 3.5, 1, 30, NULL, 1, 0, 0, '[]', 'collision', 20.0, 0);"#,
    )
    .await
    .unwrap();
    conn.execute(include_str!("../migrations/sqlite/0004_evaluation_seeds_and_yardsticks.sql")).await.unwrap();
    let rows = sqlx::query("SELECT policy, seed, scores, steps, time_counted_s, ending, trajectory FROM evaluation_results ORDER BY policy")
        .fetch_all(&mut conn)
        .await
        .unwrap();
    assert_eq!(rows.len(), 2);
    let seeds: Vec<i64> = rows.iter().map(|r| r.get("seed")).collect();
    assert_eq!(seeds, [-1, 21]);
    let scores: serde_json::Value = serde_json::from_str(rows[0].get::<&str, _>("scores")).unwrap();
    assert_eq!(
        scores,
        serde_json::json!([{"scored_by": "comfort", "safety_factor": 2.5, "shortfall": null, "unsafe_steps": 3, "outside_steps": 2}])
    );
    assert_eq!((rows[0].get::<i64, _>("steps"), rows[1].get::<String, _>("ending")), (40, "collision".to_owned()));
    assert_eq!(rows[0].get::<String, _>("trajectory"), "[[0,0,0,1,1,2.5]]");
    // The rows read back as the evaluation's rows.
    let parsed: Vec<cyclesafe::eval::Score> = serde_json::from_value(scores).unwrap();
    assert_eq!(parsed[0].shortfall, None);
}

/// `cyclesafe data import-spmd dir` into a scratch store in a child: whether it succeeded,
/// its standard error and its peak resident memory [MiB].
fn import_in_a_child(dir: &Path) -> (bool, String, f64) {
    let store = dir.join("s.sqlite");
    // The child is reaped by wait4 below, which also reports its peak resident memory.
    #[allow(clippy::zombie_processes)]
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cyclesafe"))
        .args(["--profile", "quick", "--store-url"])
        .arg(format!("sqlite://{}", store.display()))
        .args(["data", "import-spmd"])
        .arg(dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value for wait4 to fill.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: wait4 on our own child's pid, with valid pointers to locals.
    let waited = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(waited, pid);
    let ok = libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0;
    (ok, err, usage.ru_maxrss as f64 / 1024.0)
}

/// A crafted table (one 200 MB line in an 870 KB `.csv.gz`) stops the import at its line,
/// naming the file and the line, with the importer's memory far below the line's size; a
/// field over `data.max_field_bytes` stops it too.
#[test]
fn a_crafted_long_line_or_field_stops_the_import_with_bounded_memory() {
    let dir = generated(5, 3);
    let front = dir.path().join("DataFrontTargets.csv");
    let header = std::fs::read_to_string(&front).unwrap().split("\r\n").next().unwrap().to_owned();
    std::fs::remove_file(&front).unwrap();
    let gz = dir.path().join("DataFrontTargets.csv.gz");
    {
        let mut enc = flate2::write::GzEncoder::new(std::fs::File::create(&gz).unwrap(), flate2::Compression::best());
        write!(enc, "{header}\r\n10101,21,").unwrap();
        let chunk = vec![b'7'; 1 << 20];
        for _ in 0..200 {
            enc.write_all(&chunk).unwrap();
        }
        enc.write_all(b",1,3,10.0,0.0,0.0,4,3,0\r\n").unwrap();
        enc.finish().unwrap();
    }
    assert!(std::fs::metadata(&gz).unwrap().len() < 2 << 20, "the file is small; its line is not");
    let (ok, err, peak_mib) = import_in_a_child(dir.path());
    assert!(!ok, "the import failed: {err}");
    assert!(err.contains("DataFrontTargets.csv.gz") && err.contains("line 2 is longer than 65536 bytes"), "{err}");
    assert!(peak_mib < 120.0, "peak memory {peak_mib:.0} MiB for a 200 MB line");

    // A field over the field bound, on a line within the line bound.
    std::fs::remove_file(&gz).unwrap();
    let long = "9".repeat(5000);
    std::fs::write(&front, format!("{header}\r\n10101,21,{long},1,3,10.0,0.0,0.0,4,3,0\r\n")).unwrap();
    let err = read(dir.path(), &config()).unwrap_err().to_string();
    assert!(err.contains("DataFrontTargets.csv") && err.contains("line 2: field 3 is longer than 4096 bytes"), "{err}");
}

/// The first bicycle row of a generated `DataFrontTargets.csv`, split into its fields.
fn first_bicycle_row(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("DataFrontTargets.csv")).unwrap();
    let header: Vec<String> = text
        .lines()
        .next()
        .unwrap()
        .split(',')
        .map(|h| h.trim_start_matches('\u{feff}').to_ascii_lowercase())
        .collect();
    let kind = header.iter().position(|h| h == "targettype").unwrap();
    let row = text.lines().skip(1).find(|l| l.split(',').nth(kind) == Some("4")).unwrap();
    row.split(',').map(str::to_owned).collect()
}

fn column(dir: &Path, name: &str) -> usize {
    let text = std::fs::read_to_string(dir.join("DataFrontTargets.csv")).unwrap();
    text.lines()
        .next()
        .unwrap()
        .split(',')
        .position(|h| h.trim_start_matches('\u{feff}').eq_ignore_ascii_case(name))
        .unwrap()
}

#[test]
fn poisoned_values_are_counted_as_malformed_and_never_become_states() {
    let dir = generated(30, 5);
    let (clean, clean_report) = read(dir.path(), &config()).unwrap();
    // The same bicycle row, at later times, with a transversal distance of 1e308, a negative
    // range, and a closing speed no road has.
    let row = first_bicycle_row(dir.path());
    let (time, range, transversal, rate) = (
        column(dir.path(), "Time"),
        column(dir.path(), "Range"),
        column(dir.path(), "Transversal"),
        column(dir.path(), "Rangerate"),
    );
    let mut file = std::fs::OpenOptions::new().append(true).open(dir.path().join("DataFrontTargets.csv")).unwrap();
    for (k, (col, value)) in
        [(transversal, "1e308"), (range, "-5.0"), (rate, "-400"), (transversal, "NaN")].into_iter().enumerate()
    {
        let mut poisoned = row.clone();
        poisoned[col] = value.into();
        poisoned[time] = (900_000 + 10 * k).to_string();
        write!(file, "{}\r\n", poisoned.join(",")).unwrap();
    }
    drop(file);
    let (events, report) = read(dir.path(), &config()).unwrap();
    assert_eq!(report.malformed_rows, clean_report.malformed_rows + 4, "{:?}", report.malformed_examples);
    let said: Vec<&str> = report.malformed_examples.iter().map(|(_, _, m)| m.as_str()).collect();
    assert!(
        said.iter().any(|m| m.contains("Transversal: 1e308 is outside [-50, 50] (data.bounds.transversal)")),
        "{said:?}"
    );
    assert!(said.iter().any(|m| m.contains("Range: -5.0 is outside [0, 250]")), "{said:?}");
    // Nothing of them reached the events: the same events as without them.
    assert_eq!(events.len(), clean.len());
    for e in &events {
        assert!(e.samples.iter().all(|s| s.dy.abs() <= 50.0 && s.dx >= 0.0 && s.dv.abs() <= 70.0));
    }
}

#[test]
fn junk_rows_are_counted_and_only_the_first_few_kept() {
    let dir = generated(5, 6);
    let path = dir.path().join("DataFrontTargets.csv");
    let fields = std::fs::read_to_string(&path).unwrap().lines().next().unwrap().split(',').count();
    let junk = format!("{}\r\n", vec!["junk"; fields].join(","));
    let mut file = std::io::BufWriter::new(std::fs::OpenOptions::new().append(true).open(&path).unwrap());
    const JUNK: u64 = 1_000_000;
    for _ in 0..JUNK {
        file.write_all(junk.as_bytes()).unwrap();
    }
    drop(file);
    let (_, report) = read(dir.path(), &config()).unwrap();
    assert_eq!(report.malformed_rows, JUNK);
    // The report keeps a bounded number of examples, the first ones by line.
    assert_eq!(report.malformed_examples.len(), spmd::extract::MALFORMED_EXAMPLES);
    let lines: Vec<u64> = report.malformed_examples.iter().map(|(_, l, _)| *l).collect();
    assert!(lines.windows(2).all(|w| w[0] < w[1]), "{lines:?}");
    // And the importer's memory does not grow with them (it once held every one: 342 MB).
    let (ok, err, peak_mib) = import_in_a_child(dir.path());
    assert!(ok, "{err}");
    assert!(peak_mib < 100.0, "peak memory {peak_mib:.0} MiB for {JUNK} junk rows");
}

#[tokio::test]
async fn an_import_stores_events_in_the_order_read_whatever_their_scenes() {
    // Row ids are the order training reads events in: grouping them into scenes must not
    // change it (else the same data trains other models).
    let dir = tempfile::tempdir().unwrap();
    let generator = GeneratorConfig { events: 80, seed: 3, scene_share: 1.0 };
    synthetic::generate(dir.path(), &generator, |_| {}).unwrap();
    let (found, report) = read(dir.path(), &config()).unwrap();
    let key = |d: i64, t: i64, o: i64, s: i64| (d, t, o, s);
    let read_order: Vec<_> = found.iter().map(|e| key(e.device, e.trip, e.obstacle_id, e.start_time_cs)).collect();
    let mut by_scene = read_order.clone();
    by_scene.sort_by_key(|k| (k.0, k.1, k.3, k.2));
    assert_ne!(read_order, by_scene, "the tables are read in another order than the scenes group them");
    let store = store_in(dir.path()).await;
    events::import(&store, &dataset(&report, dir.path()), &found, SPLITS).await.unwrap();
    let (_, listed) = events::list(&store, None, 500, 0).await.unwrap();
    let stored: Vec<_> = listed.iter().map(|e| key(e.device, e.trip, e.obstacle_id, e.start_time_cs)).collect();
    assert_eq!(stored, read_order);
    assert!(listed.iter().all(|e| e.scene_id.is_some()));
}
