//! A seeded generator of synthetic cyclist encounters, written as the three SPMD tables in
//! exactly the real format (columns and their order, units, 10 Hz, km/h for `SpeedWsu`,
//! the 1/144 value grid of the Mobileye columns, 5 Hz sample-and-hold of `AxWsu` and
//! `YawRateWsu`, byte-order marks, CRLF, Java-style exponents), so that the importer reads it
//! exactly as it reads real data.
//!
//! The figures come from published studies (docs/model.md section 6); every distribution is listed in
//! docs/data.md. A track lasts until the cyclist is alongside the car (out of the front camera's
//! view) or until the camera loses it (track life: log-normal, median 3 s, at most 20 s).
//! Scenarios, with their shares:
//! - `pass` (55 %): the driver approaches a cyclist riding near the right edge of the lane,
//!   follows for a while (60 %) or not, then moves left and overtakes with a
//!   gamma-distributed clearance; 10 % of the followers brake harshly (>= 3 m/s^2);
//! - `hold back` (20 %): the driver slows to the cyclist's speed and follows until the
//!   cyclist turns off;
//! - `bike path` (9 %): the cyclist rides beyond the right lane line (dropped by the
//!   right-side filter);
//! - `far` (8 %): the cyclist is seen only beyond 50 m (dropped by the range filter);
//! - `short` (8 %): the track lasts under a second, as with occlusions (dropped by the
//!   duration filter).
//!
//! Every frame also holds one to three other targets (cars, trucks, motorbikes,
//! pedestrians), and a trip may hold several encounters that reuse the camera's obstacle id.
//!
//! Scenes (`generator.scene_share`, 0 by default, so that the default dataset is what it
//! was before scenes): that share of the `pass` and `hold back` encounters carries more
//! cyclists, each its own track under its own obstacle id, drawn evenly from four kinds
//! (docs/model.md section 5a): a group riding in line (2 to 4 cyclists, 3 to 8 m apart), two
//! abreast (0.8 to 1.3 m apart across the road), one on each side (the first keeping right,
//! the second just over the centre line; the driver passes between), and one oncoming in
//! the overtaking lane
//! (which caps how far left the driver moves). The other cyclists are tracked while the
//! first one's track lasts and they are 0.5 to 48 m ahead.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Gamma, LogNormal, Normal};
use serde::Serialize;

use super::GeneratorConfig;
use super::scene::SceneKind;

/// Frames per second of every table.
const HZ: f64 = 10.0;
/// Mobileye values lie on this grid [m, m/s].
const MOBILEYE_GRID: f64 = 1.0 / 144.0;
/// Lane distances lie on this grid [m].
const LANE_GRID: f64 = 1.0 / 256.0;
/// Host rows are logged from this long before a track to this long after it [s].
const HOST_MARGIN: f64 = 2.0;

/// The five kinds of encounter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EncounterKind {
    /// Follow (or not), then overtake.
    Pass,
    /// Slow down and follow.
    HoldBack,
    /// Cyclist beyond the right lane line.
    BikePath,
    /// Seen beyond 50 m only.
    Far,
    /// Track under a second.
    Short,
}

impl EncounterKind {
    fn draw(rng: &mut impl Rng) -> Self {
        let u: f64 = rng.random();
        match u {
            u if u < 0.55 => Self::Pass,
            u if u < 0.75 => Self::HoldBack,
            u if u < 0.84 => Self::BikePath,
            u if u < 0.92 => Self::Far,
            _ => Self::Short,
        }
    }
}

/// What was generated.
#[derive(Clone, Debug, Default, Serialize)]
pub struct GenerationReport {
    /// Encounters per scenario: pass, hold back, bike path, far, short.
    pub scenarios: [usize; 5],
    /// Data rows written: DataFrontTargets, DataWsu, DataLane.
    pub rows: [u64; 3],
    /// Scenes per kind, in [`SceneKind::ALL`]'s order (every encounter is a scene; the
    /// dropped scenarios are single).
    pub scenes: [usize; 5],
    /// Cyclist tracks written (one per encounter, plus the other cyclists of scenes).
    pub tracks: usize,
    /// Each encounter's scene: (device, trip, first and last row's time [cs], kind), so that
    /// what the importer makes of a scene can be checked against what was generated.
    pub truth: Vec<(i64, i64, i64, i64, SceneKind)>,
}

/// One 10 Hz frame of an encounter's ground truth, in a road frame (x along the road,
/// y left-positive from the lane centre).
#[derive(Clone, Copy, Debug)]
struct Frame {
    host_x: f64,
    host_y: f64,
    host_v: f64,
    host_a: f64,
    host_w: f64,
    cyc_x: f64,
    cyc_y: f64,
    cyc_v: f64,
    /// Whether the camera reports the cyclist in this frame.
    tracked: bool,
}

/// The truth of one encounter.
struct Encounter {
    lane_width: f64,
    frames: Vec<Frame>,
    /// The other cyclists of a scene: per cyclist, per frame, where it is (x, y, speed) and
    /// whether the camera reports it.
    others: Vec<Vec<(f64, f64, f64, bool)>>,
}

/// Another cyclist of a scene, drawn before the encounter starts.
#[derive(Clone, Copy, Debug)]
struct Companion {
    /// Along the road: ahead of the first cyclist by this much, when the host's rows start
    /// (then it rides with it, or at its own speed) [m].
    x0: f64,
    /// Lateral position from the lane centre [m] (before its sway).
    y0: f64,
    /// Its own speed [m/s], or `None` when it rides with the first cyclist.
    speed: Option<f64>,
    sway: (f64, f64, f64),
}

impl Companion {
    /// The other cyclists of a scene of `kind` around a first cyclist riding as `plan` says.
    fn draw(rng: &mut impl Rng, kind: SceneKind, plan: &Plan) -> Vec<Self> {
        let sway = |rng: &mut dyn rand::RngCore| {
            (rng.random_range(0.05..0.2), rng.random_range(0.3..0.7), rng.random_range(0.0..std::f64::consts::TAU))
        };
        match kind {
            SceneKind::Single => Vec::new(),
            SceneKind::InLine => {
                let mut ahead = 0.0;
                (0..rng.random_range(1..=3))
                    .map(|_| {
                        ahead += rng.random_range(3.0..8.0);
                        let y0 = plan.cyc_y0 + gaussian(rng, 0.15);
                        Self { x0: ahead, y0, speed: None, sway: sway(rng) }
                    })
                    .collect()
            }
            SceneKind::Abreast => {
                let (x0, y0) = (rng.random_range(-0.5..0.5), plan.cyc_y0 + rng.random_range(0.8..1.3));
                vec![Self { x0, y0, speed: None, sway: sway(rng) }]
            }
            SceneKind::BothSides => {
                // Just over the centre line (about to turn left, or on a narrow road's other
                // side), while the first one keeps right.
                let (x0, y0) = (rng.random_range(2.0..15.0), plan.lane_width / 2.0 + rng.random_range(0.2..0.8));
                let speed = plan.cyc_speed * rng.random_range(0.8..1.2);
                vec![Self { x0, y0, speed: Some(speed), sway: sway(rng) }]
            }
            SceneKind::Oncoming => {
                // It closes in on the first cyclist during the host's margin before the
                // track: from 20-35 m ahead, it is about 0-15 m ahead at the track's start.
                let x0 = rng.random_range(20.0..35.0);
                let y0 = plan.lane_width * rng.random_range(0.8..1.1);
                vec![Self { x0, y0, speed: Some(-rng.random_range(3.0..7.0)), sway: sway(rng) }]
            }
        }
    }
}

fn gaussian(rng: &mut impl Rng, sd: f64) -> f64 {
    Normal::new(0.0, sd).map_or(0.0, |n| n.sample(rng))
}

fn quantise(x: f64, grid: f64) -> f64 {
    (x / grid).round() * grid
}

/// What a simulated encounter's drivers and cyclist will do, drawn before it starts.
struct Plan {
    scenario: EncounterKind,
    lane_width: f64,
    cyc_speed: f64,
    cyc_y0: f64,
    sway: (f64, f64, f64),
    host_v0: f64,
    dx0: f64,
    clearance: f64,
    follows: bool,
    follow_gap: f64,
    brake: f64,
    follow_time: f64,
    hold_time: f64,
    track_life: f64,
    pass_lateral_speed: f64,
    pass_accel: f64,
    pass_speed: f64,
    start_shift_at: f64,
    end_at_range: f64,
    cyclist_brakes: bool,
    cyclist_brake_at: f64,
    short_len: f64,
    far_len: f64,
    /// How far left of the first cyclist the cyclist the driver passes rides (abreast).
    pass_offset: f64,
    /// The leftmost the driver's centre goes while passing (a cyclist on the left).
    pass_cap: Option<f64>,
}

impl Plan {
    /// Draws the plan of an encounter of `scenario` (the draws' order is the dataset's: a
    /// seed gives the same events).
    fn draw(rng: &mut impl Rng, scenario: EncounterKind) -> Self {
        let lane_width = rng.random_range(3.3..3.7);
        // Cyclist cruise speed: median 16 km/h, 85th percentile 22 km/h.
        let cyc_speed = LogNormal::new((16.0f64 / 3.6).ln(), 0.307).map_or(4.4, |d| d.sample(rng)).clamp(2.0, 9.0);
        // Some cyclists keep right; most ride further into the lane (narrow roads, parked
        // cars, debris at the edge), more in front of the car. The share (65 %) is calibrated
        // so that 5-10 % of the observed states are dangerous, the figure the paper gives for
        // SPMD.
        let cyc_y0 = match scenario {
            EncounterKind::BikePath => -lane_width / 2.0 - rng.random_range(0.9..2.5),
            _ if rng.random_bool(0.65) => -lane_width / 2.0 + rng.random_range(1.1..2.0),
            _ => -lane_width / 2.0 + rng.random_range(0.4..1.0),
        };
        let sway =
            (rng.random_range(0.1..0.3), rng.random_range(0.3..0.7), rng.random_range(0.0..std::f64::consts::TAU));
        // Host speed on an arterial, faster than the cyclist so that it closes in.
        let host_v0 = match scenario {
            // A far cyclist is seen briefly while the gap barely changes.
            EncounterKind::Far => cyc_speed + rng.random_range(0.0..1.0),
            _ => rng.random_range(8.0f64..20.0).max(cyc_speed + 2.0),
        };
        let dx0: f64 = match scenario {
            EncounterKind::Far => rng.random_range(54.0..75.0),
            _ => rng.random_range(12.0..35.0),
        };
        // Passing clearance, edge to edge: gamma with mean 1.5 m (18 % at or under 0.9 m), or
        // mean 2.3 m on wider roads; centre to centre adds 1.2 m.
        let clearance = if rng.random_bool(0.3) { Gamma::new(5.0, 0.46) } else { Gamma::new(5.0, 0.3) }
            .map_or(1.5, |g| g.sample(rng));
        let follows = scenario == EncounterKind::HoldBack || (scenario == EncounterKind::Pass && rng.random_bool(0.6));
        let harsh = follows && rng.random_bool(0.1);
        let follow_gap = rng.random_range(2.0..10.0);
        // A follower brakes at least as hard as it must to reach the cyclist's speed at the gap.
        let needed = (host_v0 - cyc_speed).powi(2) / (2.0 * (dx0 - follow_gap - 2.0).max(1.0));
        let brake: f64 = if harsh { rng.random_range(3.0..4.0) } else { rng.random_range(0.3..2.0) };
        Self {
            scenario,
            lane_width,
            cyc_speed,
            cyc_y0,
            sway,
            host_v0,
            dx0,
            clearance,
            follows,
            follow_gap,
            // ... up to an emergency stop's 4.5 m/s^2 (the track ends if the gap closes anyway).
            brake: brake.max(1.3 * needed).min(4.5),
            follow_time: rng.random_range(0.5..4.0),
            hold_time: rng.random_range(1.0..8.0),
            // The camera keeps a track for a while only (occlusion, field of view): median 3 s,
            // with a tail to 20 s.
            track_life: LogNormal::new(3.0f64.ln(), 0.7).map_or(3.0, |d| d.sample(rng)).min(20.0),
            pass_lateral_speed: rng.random_range(0.4..0.9),
            pass_accel: rng.random_range(0.8..2.0),
            pass_speed: cyc_speed + rng.random_range(2.0..6.0),
            // A driver who does not slow down first moves over 8-25 m behind the cyclist,
            // about 1-3 s ahead at the closing speeds here (part of the same calibration).
            start_shift_at: rng.random_range(8.0..25.0),
            end_at_range: rng.random_range(0.5..2.0),
            cyclist_brakes: rng.random_bool(0.08),
            cyclist_brake_at: rng.random_range(1.0..4.0),
            short_len: rng.random_range(0.3..0.9),
            far_len: rng.random_range(1.5..4.0),
            pass_offset: 0.0,
            pass_cap: None,
        }
    }

    /// Where the driver aims while passing the cyclists: `clearance` left of the leftmost
    /// one it passes, no further left than a cyclist on the left leaves room for.
    fn pass_target(&self, t: f64) -> f64 {
        let target = self.cyclist_y(t) + self.pass_offset + self.clearance + 1.2;
        self.pass_cap.map_or(target, |cap| target.min(cap))
    }

    /// The cyclist's planned lateral position at `t`.
    fn cyclist_y(&self, t: f64) -> f64 {
        cx_y(self.cyc_y0, self.sway.0, self.sway.1, self.sway.2, t)
    }
}

/// The host driver's state as it plays its plan.
#[derive(Default)]
struct Driver {
    following_since: Option<f64>,
    braking: bool,
    passing: bool,
}

impl Driver {
    /// The host's acceleration and lateral speed at `t`, the host at `(hy, hv)`, the cyclist
    /// `dx` ahead at speed `cv`.
    fn control(
        &mut self,
        plan: &Plan,
        rng: &mut impl Rng,
        t: f64,
        dx: f64,
        (hy, hv): (f64, f64),
        cv: f64,
    ) -> (f64, f64) {
        let p = plan;
        match p.scenario {
            EncounterKind::Pass | EncounterKind::HoldBack => {
                let can_pass = p.scenario == EncounterKind::Pass
                    && (self.passing
                        || self.following_since.is_some_and(|s| t - s > p.follow_time)
                        || (!p.follows && dx < p.start_shift_at));
                if can_pass {
                    self.passing = true;
                    let target_y = p.pass_target(t);
                    let hw = ((target_y - hy) * 1.5).clamp(-p.pass_lateral_speed, p.pass_lateral_speed);
                    (if hv < p.pass_speed { p.pass_accel } else { 0.0 }, hw)
                } else if p.follows {
                    // Keep speed until braking at `brake` just reaches the cyclist's speed at
                    // the following gap (drivers brake late), then follow.
                    let closing = hv - cv;
                    let braking_distance = closing.max(0.0).powi(2) / (2.0 * p.brake);
                    if !self.braking && dx - p.follow_gap <= braking_distance + 0.5 {
                        self.braking = true;
                    }
                    let ha = if self.braking && closing > 0.3 {
                        -p.brake
                    } else if self.braking {
                        (0.8 * (cv - hv) + 0.25 * (dx - p.follow_gap)).clamp(-p.brake, 1.0)
                    } else {
                        0.0
                    };
                    if (hv - cv).abs() < 0.7 && dx < p.follow_gap + 4.0 && self.following_since.is_none() {
                        self.following_since = Some(t);
                    }
                    (ha, 0.0)
                } else {
                    (0.0, 0.0)
                }
            }
            EncounterKind::BikePath | EncounterKind::Far | EncounterKind::Short => (0.2 * gaussian(rng, 1.0), 0.0),
        }
    }

    /// Whether the camera loses the cyclist at `t` (every track ends when the cyclist leaves
    /// the front camera's view alongside the car).
    fn track_ends(&self, plan: &Plan, t: f64, dx: f64) -> bool {
        (match plan.scenario {
            EncounterKind::Pass | EncounterKind::BikePath => false,
            EncounterKind::HoldBack => self.following_since.is_some_and(|s| t - s > plan.hold_time),
            EncounterKind::Far => t > plan.far_len,
            EncounterKind::Short => t > plan.short_len,
        }) || dx < plan.end_at_range
            || (plan.scenario != EncounterKind::Short && t > plan.track_life.max(1.2))
    }
}

/// Simulates one encounter at 10 Hz, with the other cyclists of a scene of `kind`.
fn simulate(rng: &mut impl Rng, scenario: EncounterKind, kind: SceneKind) -> Encounter {
    let dt = 1.0 / HZ;
    let mut plan = Plan::draw(rng, scenario);
    if kind == SceneKind::BothSides {
        plan.cyc_y0 = -plan.lane_width / 2.0 + rng.random_range(0.4..1.0);
    }
    let companions = Companion::draw(rng, kind, &plan);
    match kind {
        SceneKind::Abreast => plan.pass_offset = companions[0].y0 - plan.cyc_y0,
        SceneKind::BothSides | SceneKind::Oncoming => plan.pass_cap = Some(companions[0].y0 - 1.4),
        SceneKind::Single | SceneKind::InLine => {}
    }
    let mut others: Vec<Vec<(f64, f64, f64, bool)>> = vec![Vec::new(); companions.len()];
    let mut other_x: Vec<f64> = companions.iter().map(|c| plan.dx0 - plan.cyc_speed * HOST_MARGIN + c.x0).collect();
    let mut other_done = vec![false; companions.len()];
    let margin = (HOST_MARGIN * HZ) as usize;
    let mut frames = Vec::new();
    let (mut hx, mut hy, mut hv) = (0.0, rng.random_range(-0.2..0.2), plan.host_v0);
    let (mut cx, mut cv, mut ca) = (plan.dx0, plan.cyc_speed, 0.0f64);
    let mut driver = Driver::default();
    // Host frames before the track starts: cruising, rewound from the first detection.
    hx -= plan.host_v0 * HOST_MARGIN;
    cx -= plan.cyc_speed * HOST_MARGIN;
    let mut t = -HOST_MARGIN;
    let mut track_started = false;
    let mut track_done_at: Option<usize> = None;
    for n in 0.. {
        let dx = cx - hx;
        let tracked_time = t >= -1e-9;
        let (ha, hw) = if tracked_time {
            track_started = true;
            driver.control(&plan, rng, t, dx, (hy, hv), cv)
        } else {
            (0.0, 0.0)
        };
        let cyc_y = plan.cyclist_y(t) + gaussian(rng, 0.02);
        let ends = driver.track_ends(&plan, t, dx);
        let tracked = tracked_time && track_done_at.is_none() && !ends;
        if track_started && !tracked && track_done_at.is_none() {
            track_done_at = Some(n);
        }
        for (k, c) in companions.iter().enumerate() {
            let x = if c.speed.is_some() { other_x[k] } else { cx + c.x0 };
            let seen = tracked && !other_done[k] && (plan.end_at_range..48.0).contains(&(x - hx));
            let had = others[k].last().is_some_and(|o| o.3);
            other_done[k] |= had && !seen;
            let y = cx_y(c.y0, c.sway.0, c.sway.1, c.sway.2, t) + gaussian(rng, 0.02);
            others[k].push((x, y, c.speed.unwrap_or(cv), seen));
        }
        frames.push(Frame {
            host_x: hx,
            host_y: hy,
            host_v: hv,
            host_a: ha,
            host_w: hw,
            cyc_x: cx,
            cyc_y,
            cyc_v: cv,
            tracked,
        });
        if track_done_at.is_some_and(|d| n >= d + margin) {
            break;
        }
        // Cyclist: slowly varying acceleration (about 0.25 m/s^2), sometimes a 2.5 m/s^2 stop.
        ca += -ca * dt / 2.0 + gaussian(rng, 0.25 * (dt / 1.0f64).sqrt());
        let mut a_c = ca;
        if plan.cyclist_brakes && t > plan.cyclist_brake_at && t < plan.cyclist_brake_at + 1.2 {
            a_c = -2.5;
        }
        cv = (cv + a_c * dt).max(1.0);
        cx += cv * dt;
        for (x, c) in other_x.iter_mut().zip(&companions) {
            *x += c.speed.unwrap_or(cv) * dt;
        }
        hv = (hv + ha * dt).max(0.0);
        hx += hv * dt;
        hy += hw * dt;
        t += dt;
    }
    Encounter { lane_width: plan.lane_width, frames, others }
}

/// The cyclist's lateral position with its sway.
fn cx_y(y0: f64, amp: f64, freq: f64, phase: f64, t: f64) -> f64 {
    y0 + amp * (std::f64::consts::TAU * freq * t + phase).sin()
}

/// Formats a value in the SPMD export's style: the shortest float32 decimal, with a
/// Java-style exponent (`-9.5000006E-3`, `6.8342783E-2`) below 0.1 and from 1e7 on.
pub fn java_float(x: f64) -> String {
    let f = x as f32;
    if f == 0.0 {
        return "0.0".into();
    }
    let a = f.abs();
    if (0.1..1e7).contains(&a) {
        let s = format!("{f}");
        if s.contains('.') { s } else { format!("{s}.0") }
    } else {
        let s = format!("{f:E}");
        match s.split_once('E') {
            Some((m, e)) if !m.contains('.') => format!("{m}.0E{e}"),
            _ => s,
        }
    }
}

/// A table file with the real header, byte-order mark where the real one has it, CRLF.
struct TableWriter {
    out: BufWriter<File>,
    rows: u64,
}

impl TableWriter {
    fn create(path: &Path, header: &[&str], bom: bool) -> io::Result<Self> {
        let mut out = BufWriter::with_capacity(1 << 20, File::create(path)?);
        if bom {
            out.write_all(b"\xEF\xBB\xBF")?;
        }
        out.write_all(header.join(",").as_bytes())?;
        out.write_all(b"\r\n")?;
        Ok(Self { out, rows: 0 })
    }

    fn row(&mut self, fields: &[String]) -> io::Result<()> {
        self.out.write_all(fields.join(",").as_bytes())?;
        self.out.write_all(b"\r\n")?;
        self.rows += 1;
        Ok(())
    }
}

/// Header of DataFrontTargets.
pub const FRONT_HEADER: [&str; 11] = [
    "Device",
    "Trip",
    "Time",
    "TargetId",
    "ObstacleId",
    "Range",
    "Rangerate",
    "Transversal",
    "TargetType",
    "Status",
    "CIPV",
];
/// Header of DataWsu (27 columns).
pub const WSU_HEADER: [&str; 27] = [
    "Device",
    "Trip",
    "Time",
    "GpsValidWsu",
    "GpsTimeWsu",
    "LatitudeWsu",
    "LongitudeWsu",
    "AltitudeWsu",
    "GpsHeadingWsu",
    "GpsSpeedWsu",
    "HdopWsu",
    "PdopWsu",
    "FixQualityWsu",
    "GpsCoastingWsu",
    "ValidCanWsu",
    "YawRateWsu",
    "SpeedWsu",
    "TurnSngRWsu",
    "TurnSngLWsu",
    "BrakeAbsTcsWsu",
    "AxWsu",
    "PrndlWsu",
    "VsaActiveWsu",
    "HeadlampWsu",
    "WiperWsu",
    "ThrottleWsu",
    "SteerWsu",
];
/// Header of DataLane.
pub const LANE_HEADER: [&str; 8] = [
    "Device",
    "Trip",
    "Time",
    "LaneDistanceLeft",
    "LaneDistanceRight",
    "LaneHeading",
    "LaneQualityRight",
    "LaneQualityLeft",
];

/// Writes `events` encounters (seeded) as DataFrontTargets.csv, DataWsu.csv and
/// DataLane.csv in `dir`.
pub fn generate(dir: &Path, generator: &GeneratorConfig, progress: impl FnMut(usize)) -> io::Result<GenerationReport> {
    generate_with_background(dir, generator, 0.0, progress)
}

/// [`generate`], with `background_seconds` of driving without any cyclist after every
/// encounter (cars and trucks in view, host and lane rows): real tables are mostly such
/// rows, which the importer must stream past. Used by the import benchmark.
pub fn generate_with_background(
    dir: &Path,
    generator: &GeneratorConfig,
    background_seconds: f64,
    mut progress: impl FnMut(usize),
) -> io::Result<GenerationReport> {
    let GeneratorConfig { events, seed, scene_share } = *generator;
    std::fs::create_dir_all(dir)?;
    let mut front = TableWriter::create(&dir.join("DataFrontTargets.csv"), &FRONT_HEADER, true)?;
    let mut wsu = TableWriter::create(&dir.join("DataWsu.csv"), &WSU_HEADER, false)?;
    let mut lane = TableWriter::create(&dir.join("DataLane.csv"), &LANE_HEADER, true)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut report = GenerationReport::default();
    let devices: Vec<i64> = (0..40).map(|i| 10101 + 7 * i).collect();
    let mut trip_counter: i64 = 0;
    let mut done = 0;
    while done < events {
        // A trip holds one to three encounters, separated by at least five seconds.
        let device = devices[rng.random_range(0..devices.len())];
        trip_counter += 1;
        let trip = 20 + trip_counter;
        let mut time_cs: i64 = rng.random_range(0..30_000) * 10;
        let mut obstacle: i64 = rng.random_range(0..64);
        let gps_epoch_ms: i64 = 1_349_093_298_700 + trip_counter * 3_600_000;
        let (lat0, lon0) = (42.28 + rng.random_range(-0.05..0.05), -83.74 + rng.random_range(-0.05..0.05));
        let heading = rng.random_range(0.0..360.0f64);
        let in_trip = rng.random_range(1..=3).min(events - done);
        for _ in 0..in_trip {
            let scenario = EncounterKind::draw(&mut rng);
            report.scenarios[scenario as usize] += 1;
            // Drawn only when scenes are asked for, so that without them the draws (and the
            // dataset) are what they were before scenes.
            let kind = if scene_share > 0.0
                && matches!(scenario, EncounterKind::Pass | EncounterKind::HoldBack)
                && rng.random_bool(scene_share)
            {
                SceneKind::ALL[rng.random_range(1..SceneKind::ALL.len())]
            } else {
                SceneKind::Single
            };
            report.scenes[kind as usize] += 1;
            let enc = simulate(&mut rng, scenario, kind);
            report.tracks += 1 + enc.others.iter().filter(|o| o.iter().any(|f| f.3)).count();
            // The camera reuses obstacle ids: keep the id for the next encounter 30 % of
            // the time, so that only the time gap separates the two tracks.
            if !rng.random_bool(0.3) {
                obstacle = rng.random_range(0..64);
            }
            write_encounter(
                &mut rng,
                &enc,
                EncounterIds { device, trip, obstacle, start_cs: time_cs, gps_epoch_ms, lat0, lon0, heading },
                (&mut front, &mut wsu, &mut lane),
            )?;
            report.truth.push((device, trip, time_cs, time_cs + 10 * enc.frames.len() as i64, kind));
            time_cs += (enc.frames.len() as i64) * 10 + rng.random_range(50..400) * 10;
            if background_seconds > 0.0 {
                let frames = (background_seconds * HZ) as usize;
                let ids = [device.to_string(), trip.to_string()];
                write_background(&mut rng, &ids, time_cs, frames, (&mut front, &mut wsu, &mut lane))?;
                time_cs += frames as i64 * 10;
            }
            done += 1;
            progress(done);
        }
    }
    for w in [&mut front, &mut wsu, &mut lane] {
        w.out.flush()?;
    }
    report.rows = [front.rows, wsu.rows, lane.rows];
    Ok(report)
}

/// A DataFrontTargets row of a target other than the cyclist (target id `k + 2`).
struct OtherTarget {
    k: usize,
    obstacle: i64,
    kind: i64,
    range: f64,
    rate: f64,
    lateral: f64,
    cipv: bool,
}

impl OtherTarget {
    fn write(&self, front: &mut TableWriter, [device, trip, time]: [&String; 3]) -> io::Result<()> {
        front.row(&[
            device.clone(),
            trip.clone(),
            time.clone(),
            (self.k + 2).to_string(),
            self.obstacle.to_string(),
            java_float(self.range),
            java_float(quantise(self.rate, MOBILEYE_GRID)),
            java_float(quantise(self.lateral, MOBILEYE_GRID)),
            self.kind.to_string(),
            "3".into(),
            u8::from(self.cipv).to_string(),
        ])
    }
}

/// Frames of driving with other traffic only.
fn write_background(
    rng: &mut impl Rng,
    [device, trip]: &[String; 2],
    start_cs: i64,
    frames: usize,
    (front, wsu, lane): (&mut TableWriter, &mut TableWriter, &mut TableWriter),
) -> io::Result<()> {
    let f = java_float;
    let mut others = distractors(rng, 0);
    while others.len() < 2 {
        others.extend(distractors(rng, 9));
    }
    let speed = rng.random_range(8.0..20.0f64);
    for n in 0..frames {
        let time = (start_cs + 10 * n as i64).to_string();
        for (k, &(oid, kind, r0, y, dv)) in others.iter().enumerate().take(2) {
            let r = quantise(r0 + (dv * n as f64 / HZ) % 30.0, MOBILEYE_GRID).abs().max(2.0);
            let target = OtherTarget { k, obstacle: oid, kind, range: r, rate: dv, lateral: y, cipv: false };
            target.write(front, [device, trip, &time])?;
        }
        let mut row: Vec<String> = vec![device.clone(), trip.clone(), time.clone(), "1".into(), "0".into()];
        row.extend(["42.28", "-83.74", "183.78", "90.0"].map(String::from));
        row.push(f(speed));
        row.extend(["1.0", "1.7", "1", "0", "1", "0.0"].map(String::from));
        row.push(f(speed * 3.6));
        row.extend(["0.0", "0.0", "0", "0.0", "5", "0", "0", "0", "0.0", "0.0"].map(String::from));
        wsu.row(&row)?;
        lane.row(&[
            device.clone(),
            trip.clone(),
            time,
            "-1.75".into(),
            "1.75".into(),
            "0.0".into(),
            "3".into(),
            "3".into(),
        ])?;
    }
    Ok(())
}

/// Where an encounter sits in the tables.
struct EncounterIds {
    device: i64,
    trip: i64,
    obstacle: i64,
    start_cs: i64,
    gps_epoch_ms: i64,
    lat0: f64,
    lon0: f64,
    heading: f64,
}

/// Other targets in view: (obstacle id, target type, range, lateral, speed offset).
fn distractors(rng: &mut impl Rng, bike_obstacle: i64) -> Vec<(i64, i64, f64, f64, f64)> {
    let n = rng.random_range(1..=3);
    (0..n)
        .map(|k| {
            let id = (bike_obstacle + 1 + k * 17 + rng.random_range(0..5)) % 64;
            let kind = [0, 0, 0, 1, 2, 3][rng.random_range(0..6)];
            (id, kind, rng.random_range(15.0..80.0), rng.random_range(-6.0..4.0), rng.random_range(-2.0..2.0))
        })
        .collect()
}

fn write_encounter(
    rng: &mut impl Rng,
    enc: &Encounter,
    ids: EncounterIds,
    (front, wsu, lane): (&mut TableWriter, &mut TableWriter, &mut TableWriter),
) -> io::Result<()> {
    let f = java_float;
    let others = distractors(rng, ids.obstacle);
    let bias_ax = gaussian(rng, 0.03);
    let lane_quality = if rng.random_bool(0.9) { rng.random_range(2..=3) } else { rng.random_range(0..=1) };
    let (mut held_ax, mut held_yaw) = (0.0, 0.0);
    let (mut lat, mut lon) = (ids.lat0, ids.lon0);
    let id = |n: usize| [ids.device.to_string(), ids.trip.to_string(), (ids.start_cs + 10 * n as i64).to_string()];
    for (n, fr) in enc.frames.iter().enumerate() {
        let [device, trip, time] = id(n);
        // Mobileye targets: the cyclist while tracked, the scene's other cyclists while
        // tracked (target ids 6 on, obstacle ids clear of the other targets'), and the other
        // targets.
        if fr.tracked {
            front.row(&cyclist_row(rng, fr, (1, ids.obstacle), [&device, &trip, &time]))?;
        }
        for (k, other) in enc.others.iter().enumerate() {
            let (cyc_x, cyc_y, cyc_v, seen) = other[n];
            if seen {
                let ids_k = (6 + k as i64, (ids.obstacle + 10 + 2 * k as i64) % 64);
                let at = Frame { cyc_x, cyc_y, cyc_v, ..*fr };
                front.row(&cyclist_row(rng, &at, ids_k, [&device, &trip, &time]))?;
            }
        }
        if fr.tracked || n % 3 == 0 {
            for (k, &(oid, kind, r0, y, dv)) in others.iter().enumerate() {
                let r = quantise(r0 + dv * n as f64 / HZ, MOBILEYE_GRID);
                if r <= 1.0 {
                    continue;
                }
                let rate = dv + gaussian(rng, 0.1);
                let target =
                    OtherTarget { k, obstacle: oid, kind, range: r, rate, lateral: y, cipv: k == 0 && kind == 0 };
                target.write(front, [&device, &trip, &time])?;
            }
        }
        // Host: AxWsu and YawRateWsu refresh at 5 Hz (values repeat in pairs).
        if n % 2 == 0 {
            held_ax = fr.host_a + bias_ax + gaussian(rng, 0.05);
            held_yaw = (fr.host_w / fr.host_v.max(1.0)).to_degrees() + gaussian(rng, 0.2);
        }
        let step = fr.host_v / HZ;
        lat += step * ids.heading.to_radians().cos() / 111_320.0;
        lon += step * ids.heading.to_radians().sin() / (111_320.0 * lat.to_radians().cos());
        let gps = HostGps { epoch_ms: ids.gps_epoch_ms + 100 * n as i64, lat, lon, heading: ids.heading };
        wsu.row(&host_row(rng, fr, gps, (held_ax, held_yaw), [&device, &trip, &time]))?;
        // Lane model: distances from the host's centre line, left negative, right positive.
        let left = quantise(fr.host_y - enc.lane_width / 2.0 + gaussian(rng, 0.02), LANE_GRID);
        let right = quantise(fr.host_y + enc.lane_width / 2.0 + gaussian(rng, 0.02), LANE_GRID);
        lane.row(&[
            device,
            trip,
            time,
            format!("{left:.6}"),
            format!("{right:.6}"),
            f(fr.host_w / fr.host_v.max(1.0) + gaussian(rng, 0.002)),
            lane_quality.to_string(),
            lane_quality.to_string(),
        ])?;
    }
    Ok(())
}

/// The cyclist's `DataFrontTargets` row in frame `fr` under (target id, obstacle id) (range,
/// range rate and transversal with the camera's noise and quantisation).
fn cyclist_row(
    rng: &mut impl Rng,
    fr: &Frame,
    (target, obstacle): (i64, i64),
    [device, trip, time]: [&String; 3],
) -> [String; 11] {
    let f = java_float;
    let dx = fr.cyc_x - fr.host_x;
    let range = quantise(dx + gaussian(rng, 0.08 + 0.004 * dx.abs()), MOBILEYE_GRID);
    let rate = quantise(fr.cyc_v - fr.host_v + gaussian(rng, 0.12), MOBILEYE_GRID);
    // Transversal in Mobileye's right-positive frame, centre to centre.
    let transversal = quantise(-(fr.cyc_y - fr.host_y) + gaussian(rng, 0.04), MOBILEYE_GRID);
    [
        device.clone(),
        trip.clone(),
        time.clone(),
        target.to_string(),
        obstacle.to_string(),
        f(range),
        f(rate),
        f(transversal),
        "4".into(),
        "3".into(),
        "0".into(),
    ]
}

/// Where the host is by GPS.
#[derive(Clone, Copy)]
struct HostGps {
    epoch_ms: i64,
    lat: f64,
    lon: f64,
    heading: f64,
}

/// The host's `DataWsu` row in frame `fr`, with the 5 Hz acceleration and yaw rate `held`.
fn host_row(
    rng: &mut impl Rng,
    fr: &Frame,
    gps: HostGps,
    (held_ax, held_yaw): (f64, f64),
    [device, trip, time]: [&String; 3],
) -> Vec<String> {
    let f = java_float;
    let speed_kmh = (fr.host_v * 3.6 + gaussian(rng, 0.1)).max(0.0);
    vec![
        device.clone(),
        trip.clone(),
        time.clone(),
        "1".into(),
        gps.epoch_ms.to_string(),
        format!("{:.6}", gps.lat),
        format!("{:.6}", gps.lon),
        "183.78".into(),
        f(gps.heading),
        f(fr.host_v + gaussian(rng, 0.05)),
        "1.0".into(),
        "1.7".into(),
        "1".into(),
        "0".into(),
        "1".into(),
        f(held_yaw),
        f(speed_kmh),
        "0.0".into(),
        "0.0".into(),
        "0".into(),
        f(held_ax),
        "5".into(),
        "0".into(),
        "0".into(),
        "0".into(),
        f((fr.host_a.max(0.0) * 12.0).min(60.0)),
        f(fr.host_w * 20.0),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn java_style_numbers() {
        assert_eq!(java_float(67.645844).parse::<f32>().unwrap(), 67.645844f64 as f32);
        assert!(!java_float(67.645844).contains('E'));
        let small = java_float(-0.0095000006);
        assert!(small.starts_with("-9.5") && small.ends_with("E-3"), "{small}");
        assert_eq!(small.parse::<f32>().unwrap(), -0.0095000006f64 as f32);
        assert_eq!(java_float(2.0), "2.0");
        assert_eq!(java_float(0.0), "0.0");
        assert_eq!(java_float(1.0e-4), "1.0E-4");
    }

    #[test]
    fn scenarios_end_as_designed() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let s = EncounterKind::draw(&mut rng);
            let e = simulate(&mut rng, s, SceneKind::Single);
            let tracked: Vec<&Frame> = e.frames.iter().filter(|f| f.tracked).collect();
            let secs = tracked.len() as f64 / HZ;
            match s {
                EncounterKind::Short => assert!(secs < 1.0, "{secs}"),
                EncounterKind::Far => assert!(tracked.iter().all(|f| f.cyc_x - f.host_x > 50.0)),
                EncounterKind::BikePath => assert!(tracked.iter().all(|f| f.cyc_y < -e.lane_width / 2.0)),
                EncounterKind::Pass => {
                    // Alongside the cyclist, or when the camera loses the track.
                    let last = tracked.last().unwrap();
                    assert!(last.cyc_x - last.host_x < 4.0 || secs >= 1.1, "{secs}");
                }
                EncounterKind::HoldBack => {
                    // After following, when the camera loses it, or alongside if even an
                    // emergency stop could not keep the gap.
                    let last = tracked.last().unwrap();
                    assert!(secs >= 1.0 || last.cyc_x - last.host_x < 4.0, "{secs}");
                }
            }
            // Host rows cover the track with margins.
            let first = e.frames.iter().position(|f| f.tracked).unwrap();
            assert!(first >= (HOST_MARGIN * HZ) as usize - 1);
        }
    }
}
