//! From the three SPMD tables to cyclist events.
//!
//! Memory is bounded by the bicycle detections, not by the tables: DataFrontTargets is
//! streamed keeping only bicycle rows; the host and lane tables are then streamed keeping
//! only rows at the times of those tracks (plus a smoothing margin).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use serde::Serialize;

use sha2::{Digest, Sha256};

use super::table::{Malformed, Row, RowLimits, Table, TableError, TableKind, find_table, open_table};
use crate::data::event::{CyclistEvent, DropReason, Sample};
use crate::data::smoothing::smooth_with_derivative;
use crate::data::{DataConfig, ImportBounds, TransversalSign};

/// Mobileye's `TargetType` of a bicycle.
pub const BICYCLE: i64 = 4;
/// Malformed rows listed in the report (all are counted).
pub const MALFORMED_EXAMPLES: usize = 20;

/// What an import read and found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ImportReport {
    /// Data rows per table: DataFrontTargets, DataWsu, DataLane.
    pub rows: [u64; 3],
    /// The files read.
    pub files: Vec<PathBuf>,
    /// Malformed rows in all tables.
    pub malformed_rows: u64,
    /// The first malformed rows, with file and line.
    pub malformed_examples: Vec<(String, u64, String)>,
    /// Bicycle detections.
    pub bicycle_rows: u64,
    /// Bicycle detections with no valid host row at their time (left out of the samples).
    pub samples_without_host: u64,
    /// Tracks with no valid host row at any detection (no event can be made of them).
    pub tracks_without_host: usize,
    /// Tracks found (with at least one usable detection).
    pub events_found: usize,
    /// Tracks kept by every filter.
    pub events_kept: usize,
    /// Tracks dropped, per filter (each counted under the first filter that drops it).
    pub dropped: [usize; 3],
    /// sha256 over the three tables' text, in table order.
    pub content_sha256: String,
}

/// Progress of one table: rows read, bytes read, bytes in all.
pub type ProgressFn<'a> = dyn Fn(TableKind, u64, u64, u64) + 'a;

/// Bicycle detections by (device, trip, obstacle id).
type Bikes = HashMap<(i64, i64, i64), Vec<BikeRow>>;

#[derive(Clone, Copy, Debug)]
struct BikeRow {
    time: i64,
    range: f64,
    range_rate: f64,
    transversal: f64,
}

#[derive(Clone, Copy, Debug)]
struct HostRow {
    time: i64,
    speed: f64,
    ax: f64,
}

#[derive(Clone, Copy, Debug)]
struct LaneRow {
    time: i64,
    left: Option<f64>,
    right: Option<f64>,
}

type TripKey = (i64, i64);

struct Track {
    device: i64,
    trip: i64,
    obstacle: i64,
    rows: Vec<BikeRow>,
}

/// Where malformed rows are counted, and the first few kept.
struct MalformedLog<'r> {
    report: &'r mut ImportReport,
}

fn bad_field(path: &Path, row: &Row<'_>, column: &str) -> Malformed {
    Malformed {
        path: path.to_owned(),
        line: row.line,
        message: format!("column {column}: `{}` is not a number", cut(row.text_of(column))),
    }
}

/// At most 40 characters of a field, for messages.
fn cut(text: &str) -> String {
    let mut out: String = text.chars().take(40).collect();
    if out.len() < text.len() {
        out.push_str("...");
    }
    out
}

/// Field `i` of `row`, named `column`, as a number within `bounds` (`data.bounds.<key>`);
/// a row with anything else is malformed.
fn bounded(path: &Path, row: &Row<'_>, i: usize, column: &str, key: &str, bounds: [f64; 2]) -> Result<f64, Malformed> {
    let v = row.float(i).ok_or_else(|| bad_field(path, row, column))?;
    if crate::data::settings::within(v, bounds) {
        Ok(v)
    } else {
        Err(Malformed {
            path: path.to_owned(),
            line: row.line,
            message: format!(
                "column {column}: {} is outside [{}, {}] (data.bounds.{key})",
                cut(row.text(i)),
                bounds[0],
                bounds[1]
            ),
        })
    }
}

/// Streams `table`, calling `f` with each row; reports progress every 65,536 rows. Bad rows
/// are counted and the first [`MALFORMED_EXAMPLES`] kept, in line order: memory stays
/// bounded however many junk rows a file holds.
fn stream(
    table: Table,
    progress: &ProgressFn<'_>,
    log: &mut MalformedLog<'_>,
    mut f: impl FnMut(&Path, &Row<'_>) -> Result<(), Malformed>,
) -> Result<(u64, String), TableError> {
    let kind = table.kind;
    let total = table.file_bytes;
    let counter = table.bytes_read.clone();
    let path = table.path.clone();
    let mut rows = 0u64;
    // Bad values (found here) and bad rows (found by the CSV layer) come in line order each;
    // the first few of both hold the first few of all.
    let (mut bad_values, mut bad_rows) = (FirstFew::default(), FirstFew::default());
    let result = table.for_each_row(
        |row| {
            rows += 1;
            if rows.is_multiple_of(65_536) {
                progress(kind, rows, counter.load(Ordering::Relaxed), total);
            }
            if let Err(m) = f(&path, row) {
                bad_values.push(m);
            }
        },
        |m| bad_rows.push(m),
    );
    let mut first = bad_values.kept;
    first.append(&mut bad_rows.kept);
    first.sort_by_key(|m| m.line);
    first.truncate(MALFORMED_EXAMPLES);
    log.report.malformed_rows += bad_values.count + bad_rows.count;
    for m in first {
        if log.report.malformed_examples.len() < MALFORMED_EXAMPLES {
            log.report.malformed_examples.push((m.path.display().to_string(), m.line, m.message));
        }
    }
    progress(kind, rows, counter.load(Ordering::Relaxed), total);
    result
}

/// A count of bad rows and the first [`MALFORMED_EXAMPLES`] of them.
#[derive(Default)]
struct FirstFew {
    count: u64,
    kept: Vec<Malformed>,
}

impl FirstFew {
    fn push(&mut self, m: Malformed) {
        self.count += 1;
        if self.kept.len() < MALFORMED_EXAMPLES {
            self.kept.push(m);
        }
    }
}

/// Whether `time` lies in one of the sorted, merged `intervals`.
fn in_intervals(intervals: &[(i64, i64)], time: i64) -> bool {
    let i = intervals.partition_point(|&(lo, _)| lo <= time);
    i > 0 && time <= intervals[i - 1].1
}

/// How an import opens a table's file (an import job's opener refuses the store's own files,
/// `app::user_files`).
pub type Opener<'a> = dyn Fn(&Path) -> Result<std::fs::File, String> + 'a;

/// Opens files as `std::fs::File::open` does.
pub fn plain_open(path: &Path) -> Result<std::fs::File, String> {
    std::fs::File::open(path).map_err(|e| e.to_string())
}

/// Reads the three tables in `dir`, each opened by `open`, and extracts the cyclist events.
pub fn read_spmd_dir(
    dir: &Path,
    data: &DataConfig,
    open: &Opener<'_>,
    progress: &ProgressFn<'_>,
) -> Result<(Vec<CyclistEvent>, ImportReport), TableError> {
    let paths = [
        find_table(dir, TableKind::FrontTargets)?,
        find_table(dir, TableKind::Wsu)?,
        find_table(dir, TableKind::Lane)?,
    ];
    // Open all three first, so that a file that is not an SPMD table is rejected before
    // anything is read.
    let limits = RowLimits { line_bytes: data.max_line_bytes, field_bytes: data.max_field_bytes };
    let file = |path: &Path| open(path).map_err(|message| TableError::Io { path: path.to_owned(), message });
    let front = open_table(
        file(&paths[0])?,
        &paths[0],
        TableKind::FrontTargets,
        &["Device", "Trip", "Time", "ObstacleId", "Range", "Rangerate", "Transversal", "TargetType"],
        limits,
    )?;
    let wsu_columns = ["Device", "Trip", "Time", "ValidCanWsu", "SpeedWsu", "AxWsu"];
    let wsu = open_table(file(&paths[1])?, &paths[1], TableKind::Wsu, &wsu_columns, limits)?;
    let lane = open_table(
        file(&paths[2])?,
        &paths[2],
        TableKind::Lane,
        &["Device", "Trip", "Time", "LaneDistanceLeft", "LaneDistanceRight", "LaneQualityLeft", "LaneQualityRight"],
        limits,
    )?;
    let mut report = ImportReport { files: paths.to_vec(), ..Default::default() };
    let mut hashes = Vec::new();

    // 1. Bicycle detections, grouped by (device, trip, obstacle id).
    let bikes = read_bicycles(front, progress, &mut report, &mut hashes, &data.bounds)?;
    // 2. Tracks: split at time gaps; the camera reuses obstacle ids.
    let tracks = split_tracks(bikes, (data.track_gap * 100.0).round() as i64);
    // Times of host and lane rows needed: each track plus a smoothing margin.
    let wanted = wanted_times(&tracks, (data.smoothing_window * 100.0).ceil() as i64);
    let needed =
        |device: i64, trip: i64, time: i64| wanted.get(&(device, trip)).is_some_and(|iv| in_intervals(iv, time));
    // 3. Host rows at those times (valid CAN only).
    let hosts = read_hosts(wsu, progress, &mut report, &mut hashes, &needed, &data.bounds)?;
    // 4. Lane rows at those times; a side is usable at quality >= data.usable_lane_quality.
    let lanes = read_lanes(lane, progress, &mut report, &mut hashes, &needed, data)?;
    // 5. Events.
    let events = assemble_events(tracks, &hosts, &lanes, data, &mut report);
    let mut all = Sha256::new();
    for h in &hashes {
        all.update(h.as_bytes());
    }
    report.content_sha256 = format!("{:x}", all.finalize());
    Ok((events, report))
}

/// The bicycle detections of `DataFrontTargets`, grouped by (device, trip, obstacle id).
fn read_bicycles(
    front: Table,
    progress: &ProgressFn<'_>,
    report: &mut ImportReport,
    hashes: &mut Vec<String>,
    bounds: &ImportBounds,
) -> Result<Bikes, TableError> {
    let mut bikes: Bikes = HashMap::new();
    let mut bicycle_rows = 0u64;
    let mut log = MalformedLog { report };
    let (rows, hash) = stream(front, progress, &mut log, |path, row| {
        let target_type = row.int(7).ok_or_else(|| bad_field(path, row, "TargetType"))?;
        if target_type != BICYCLE {
            return Ok(());
        }
        let int = |i: usize, name: &str| row.int(i).ok_or_else(|| bad_field(path, row, name));
        let key = (int(0, "Device")?, int(1, "Trip")?, int(3, "ObstacleId")?);
        let r = BikeRow {
            time: int(2, "Time")?,
            range: bounded(path, row, 4, "Range", "range", bounds.range)?,
            range_rate: bounded(path, row, 5, "Rangerate", "range_rate", bounds.range_rate)?,
            transversal: bounded(path, row, 6, "Transversal", "transversal", bounds.transversal)?,
        };
        bicycle_rows += 1;
        bikes.entry(key).or_default().push(r);
        Ok(())
    })?;
    log.report.rows[0] = rows;
    log.report.bicycle_rows = bicycle_rows;
    hashes.push(hash);
    Ok(bikes)
}

/// Each obstacle's detections in time order, split where they are more than `gap_cs`
/// centiseconds apart.
fn split_tracks(mut bikes: Bikes, gap_cs: i64) -> Vec<Track> {
    let mut tracks: Vec<Track> = Vec::new();
    let mut keys: Vec<_> = bikes.keys().copied().collect();
    keys.sort_unstable();
    for key in keys {
        let mut rows = bikes.remove(&key).unwrap_or_default();
        rows.sort_by_key(|r| r.time);
        rows.dedup_by_key(|r| r.time);
        let mut current: Vec<BikeRow> = Vec::new();
        for r in rows {
            if current.last().is_some_and(|last| r.time - last.time > gap_cs) {
                tracks.push(Track { device: key.0, trip: key.1, obstacle: key.2, rows: std::mem::take(&mut current) });
            }
            current.push(r);
        }
        if !current.is_empty() {
            tracks.push(Track { device: key.0, trip: key.1, obstacle: key.2, rows: current });
        }
    }
    tracks
}

/// Per trip, the sorted, merged time intervals the tracks cover, widened by `margin_cs`.
fn wanted_times(tracks: &[Track], margin_cs: i64) -> HashMap<TripKey, Vec<(i64, i64)>> {
    let mut wanted: HashMap<TripKey, Vec<(i64, i64)>> = HashMap::new();
    for t in tracks {
        let (lo, hi) = (t.rows[0].time - margin_cs, t.rows[t.rows.len() - 1].time + margin_cs);
        wanted.entry((t.device, t.trip)).or_default().push((lo, hi));
    }
    for intervals in wanted.values_mut() {
        intervals.sort_unstable();
        let mut merged: Vec<(i64, i64)> = Vec::with_capacity(intervals.len());
        for &(lo, hi) in intervals.iter() {
            match merged.last_mut() {
                Some(last) if lo <= last.1 => last.1 = last.1.max(hi),
                _ => merged.push((lo, hi)),
            }
        }
        *intervals = merged;
    }
    wanted
}

/// The host rows (`DataWsu`, valid CAN only) at the times `needed`, per trip in time order.
fn read_hosts(
    wsu: Table,
    progress: &ProgressFn<'_>,
    report: &mut ImportReport,
    hashes: &mut Vec<String>,
    needed: &dyn Fn(i64, i64, i64) -> bool,
    bounds: &ImportBounds,
) -> Result<HashMap<TripKey, Vec<HostRow>>, TableError> {
    let mut hosts: HashMap<TripKey, Vec<HostRow>> = HashMap::new();
    let mut log = MalformedLog { report };
    let (rows, hash) = stream(wsu, progress, &mut log, |path, row| {
        let int = |i: usize, name: &str| row.int(i).ok_or_else(|| bad_field(path, row, name));
        let (device, trip, time) = (int(0, "Device")?, int(1, "Trip")?, int(2, "Time")?);
        if !needed(device, trip, time) {
            return Ok(());
        }
        if int(3, "ValidCanWsu")? != 1 {
            return Ok(());
        }
        let kmh = [bounds.speed[0] * 3.6, bounds.speed[1] * 3.6];
        let speed = bounded(path, row, 4, "SpeedWsu", "speed", kmh)? / 3.6;
        let ax = bounded(path, row, 5, "AxWsu", "accel", bounds.accel)?;
        hosts.entry((device, trip)).or_default().push(HostRow { time, speed, ax });
        Ok(())
    })?;
    log.report.rows[1] = rows;
    hashes.push(hash);
    for v in hosts.values_mut() {
        v.sort_by_key(|r| r.time);
    }
    Ok(hosts)
}

/// The lane rows (`DataLane`) at the times `needed`, per trip in time order; a side is
/// usable at quality >= `usable_quality`.
fn read_lanes(
    lane: Table,
    progress: &ProgressFn<'_>,
    report: &mut ImportReport,
    hashes: &mut Vec<String>,
    needed: &dyn Fn(i64, i64, i64) -> bool,
    data: &DataConfig,
) -> Result<HashMap<TripKey, Vec<LaneRow>>, TableError> {
    let mut lanes: HashMap<TripKey, Vec<LaneRow>> = HashMap::new();
    let mut log = MalformedLog { report };
    let q_min = i64::from(data.usable_lane_quality);
    let bounds = data.bounds.lane_distance;
    let (rows, hash) = stream(lane, progress, &mut log, |path, row| {
        let int = |i: usize, name: &str| row.int(i).ok_or_else(|| bad_field(path, row, name));
        let (device, trip, time) = (int(0, "Device")?, int(1, "Trip")?, int(2, "Time")?);
        if !needed(device, trip, time) {
            return Ok(());
        }
        let left = bounded(path, row, 3, "LaneDistanceLeft", "lane_distance", bounds)?;
        let right = bounded(path, row, 4, "LaneDistanceRight", "lane_distance", bounds)?;
        let (ql, qr) = (int(5, "LaneQualityLeft")?, int(6, "LaneQualityRight")?);
        lanes.entry((device, trip)).or_default().push(LaneRow {
            time,
            left: (ql >= q_min).then_some(left),
            right: (qr >= q_min).then_some(right),
        });
        Ok(())
    })?;
    log.report.rows[2] = rows;
    hashes.push(hash);
    for v in lanes.values_mut() {
        v.sort_by_key(|r| r.time);
    }
    Ok(lanes)
}

/// The events of `tracks`, with what became of them counted in `report`.
fn assemble_events(
    tracks: Vec<Track>,
    hosts: &HashMap<TripKey, Vec<HostRow>>,
    lanes: &HashMap<TripKey, Vec<LaneRow>>,
    data: &DataConfig,
    report: &mut ImportReport,
) -> Vec<CyclistEvent> {
    let mut events = Vec::with_capacity(tracks.len());
    for track in tracks {
        let host = hosts.get(&(track.device, track.trip)).map_or(&[][..], |v| &v[..]);
        let lane = lanes.get(&(track.device, track.trip)).map_or(&[][..], |v| &v[..]);
        let (event, missing) = build_event(&track, host, lane, data);
        report.samples_without_host += missing;
        match event {
            Some(e) => events.push(e),
            None => report.tracks_without_host += 1,
        }
    }
    report.events_found = events.len();
    for e in &events {
        match e.dropped_by {
            None => report.events_kept += 1,
            Some(r) => report.dropped[DropReason::ALL.iter().position(|x| *x == r).unwrap_or(0)] += 1,
        }
    }
    events
}

/// The event of one track (`None` if no detection has a host row); also returns how many
/// detections had no host row.
fn build_event(track: &Track, host: &[HostRow], lane: &[LaneRow], data: &DataConfig) -> (Option<CyclistEvent>, u64) {
    let exact = |time: i64| host.binary_search_by_key(&time, |h| h.time).ok().map(|i| host[i]);
    let lane_at = |time: i64| lane.binary_search_by_key(&time, |l| l.time).ok().map(|i| lane[i]);
    let start = track.rows[0].time;
    let end = track.rows[track.rows.len() - 1].time;
    let mut rows: Vec<(BikeRow, HostRow, Option<LaneRow>)> = Vec::with_capacity(track.rows.len());
    let mut missing = 0;
    for r in &track.rows {
        match exact(r.time) {
            Some(h) => rows.push((*r, h, lane_at(r.time))),
            None => missing += 1,
        }
    }
    if rows.is_empty() {
        return (None, missing);
    }
    // Smoothing differentiator over about one second (docs/model.md section 6): the host's acceleration
    // (refreshed at 5 Hz) and the range rate's derivative.
    let half = data.smoothing_window / 2.0;
    let t: Vec<f64> = rows.iter().map(|(b, _, _)| (b.time - start) as f64 / 100.0).collect();
    let host_window: Vec<&HostRow> = host.iter().filter(|h| h.time >= start - 100 && h.time <= end + 100).collect();
    let ht: Vec<f64> = host_window.iter().map(|h| (h.time - start) as f64 / 100.0).collect();
    let hax: Vec<f64> = host_window.iter().map(|h| h.ax).collect();
    let host_fit = smooth_with_derivative(&ht, &hax, half);
    let rr: Vec<f64> = rows.iter().map(|(b, _, _)| b.range_rate).collect();
    let rr_fit = smooth_with_derivative(&t, &rr, half);
    let sign = match data.transversal_sign {
        TransversalSign::RightPositive => -1.0,
        TransversalSign::LeftPositive => 1.0,
    };
    let mut samples = Vec::with_capacity(rows.len());
    let (mut x, mut last_y) = (0.0, 0.0);
    for (n, (b, h, l)) in rows.iter().enumerate() {
        if n > 0 {
            let (prev_t, prev_v) = (t[n - 1], rows[n - 1].1.speed);
            x += 0.5 * (prev_v + h.speed) * (t[n] - prev_t);
        }
        let tn = t[n];
        let host_accel = ht.binary_search_by(|v| v.total_cmp(&tn)).map_or_else(|_| h.ax, |i| host_fit[i].0);
        let (lane_left, lane_right) = match l {
            Some(l) => (l.left.map(|v| -v), l.right),
            None => (None, None),
        };
        // Left-positive offset from the lane centre: the centre lies at (L + R) / 2 in the
        // camera's right-positive frame.
        if let (Some(l), Some(r)) = (l.and_then(|l| l.left), l.and_then(|l| l.right)) {
            last_y = (l + r) / 2.0;
        }
        samples.push(Sample {
            t: tn,
            dx: b.range,
            dv: b.range_rate,
            dy: sign * b.transversal,
            cyclist_accel: host_accel + rr_fit[n].1,
            host_speed: h.speed,
            host_accel,
            lane_left,
            lane_right,
            host_x: x,
            host_y: last_y,
        });
    }
    let mut event = CyclistEvent {
        device: track.device,
        trip: track.trip,
        obstacle_id: track.obstacle,
        start_time_cs: start,
        end_time_cs: end,
        samples,
        dropped_by: None,
    };
    event.dropped_by = apply_filters(&event, data);
    (Some(event), missing)
}

/// The first filter of docs/model.md section 6 that drops `event`.
pub fn apply_filters(event: &CyclistEvent, data: &DataConfig) -> Option<DropReason> {
    let s = event.summary();
    if s.max_range_m > data.max_range {
        return Some(DropReason::MaxRange);
    }
    if s.duration_s < data.min_duration {
        return Some(DropReason::MinDuration);
    }
    // Beyond the right lane line for the whole event: right-positive lateral position
    // (-dy) past the line by more than the margin, at every sample where the line is known.
    let judged: Vec<bool> =
        event.samples.iter().filter_map(|x| x.lane_right.map(|right| -x.dy > right + data.right_side_margin)).collect();
    if !judged.is_empty() && judged.iter().all(|&b| b) {
        return Some(DropReason::RightSide);
    }
    None
}
