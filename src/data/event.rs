//! Cyclist events: the domain types shared by the importer, the generator and the store.

use serde::{Deserialize, Serialize};

/// One time step of an event in the model's frame (docs/model.md section 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time since the event's first detection [s].
    pub t: f64,
    /// Longitudinal range, cyclist ahead > 0 [m].
    pub dx: f64,
    /// Range rate, closing < 0 [m/s].
    pub dv: f64,
    /// Lateral range, cyclist to the left > 0 [m].
    pub dy: f64,
    /// Cyclist longitudinal acceleration (host acceleration plus d(range rate)/dt) [m/s^2].
    pub cyclist_accel: f64,
    /// Host speed [m/s].
    pub host_speed: f64,
    /// Host longitudinal acceleration, smoothed [m/s^2].
    pub host_accel: f64,
    /// Distance from the host's centre line to the left lane line [m], if usable.
    pub lane_left: Option<f64>,
    /// Distance from the host's centre line to the right lane line [m], if usable.
    pub lane_right: Option<f64>,
    /// Host position along the road from the event's start [m].
    pub host_x: f64,
    /// Host position left of the lane centre [m].
    pub host_y: f64,
}

/// Why an event is not used (docs/model.md section 6), in the order the filters apply.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The maximum longitudinal range exceeds `data.max_range`.
    MaxRange,
    /// The event lasts less than `data.min_duration`.
    MinDuration,
    /// The cyclist is beyond the right lane line for the whole event.
    RightSide,
}

impl DropReason {
    /// The name stored in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::MaxRange => "max_range",
            Self::MinDuration => "min_duration",
            Self::RightSide => "right_side",
        }
    }

    /// Every reason, in filter order.
    pub const ALL: [DropReason; 3] = [Self::MaxRange, Self::MinDuration, Self::RightSide];
}

/// One Mobileye track of a bicycle target from first to last detection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CyclistEvent {
    /// SPMD vehicle id.
    pub device: i64,
    /// SPMD ignition cycle.
    pub trip: i64,
    /// Camera track id (reused by the camera; unique with the start time).
    pub obstacle_id: i64,
    /// First detection [cs since the logger started].
    pub start_time_cs: i64,
    /// Last detection [cs].
    pub end_time_cs: i64,
    /// The time series.
    pub samples: Vec<Sample>,
    /// The first filter that drops the event, if any.
    pub dropped_by: Option<DropReason>,
}

/// Summary figures of an event.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EventSummary {
    /// Last minus first detection [s].
    pub duration_s: f64,
    /// Largest dx [m].
    pub max_range_m: f64,
    /// Smallest dx [m].
    pub min_range_m: f64,
    /// Smallest |dy| [m].
    pub min_lateral_m: f64,
    /// Mean host speed [m/s].
    pub mean_host_speed: Option<f64>,
    /// Mean cyclist speed (host speed + dv) [m/s].
    pub mean_cyclist_speed: Option<f64>,
}

impl CyclistEvent {
    /// Summary figures (ranges over the samples; zero for an event without samples).
    pub fn summary(&self) -> EventSummary {
        let s = &self.samples;
        let fold = |f: fn(&Sample) -> f64, pick: fn(f64, f64) -> f64, init: f64| {
            if s.is_empty() { 0.0 } else { s.iter().map(f).fold(init, pick) }
        };
        let mean = |f: fn(&Sample) -> f64| (!s.is_empty()).then(|| s.iter().map(f).sum::<f64>() / s.len() as f64);
        EventSummary {
            duration_s: (self.end_time_cs - self.start_time_cs) as f64 / 100.0,
            max_range_m: fold(|x| x.dx, f64::max, f64::NEG_INFINITY),
            min_range_m: fold(|x| x.dx, f64::min, f64::INFINITY),
            min_lateral_m: fold(|x| x.dy.abs(), f64::min, f64::INFINITY),
            mean_host_speed: mean(|x| x.host_speed),
            mean_cyclist_speed: mean(|x| x.host_speed + x.dv),
        }
    }
}
