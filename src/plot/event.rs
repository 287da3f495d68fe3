//! One evaluated event (the paper's Figure 2): the cyclist, the human driver and the policies
//! in the road frame, with dots at the same instants (every second), a star at the start and
//! a circle at the goal, and the lane lines.

use std::path::Path;

use anyhow::{Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{FAMILY, ImageFormat, ensure_font};
use crate::eval::{EvalPolicy, EventRow};
use crate::nav::env::Road;

/// What the picture shows.
pub struct EventPicture<'a> {
    /// The title.
    pub title: String,
    /// The road.
    pub road: Road,
    /// The goal's longitudinal position [m].
    pub goal_x: f64,
    /// The event's rows (the human's carries the cyclist's track), one run per learned policy
    /// ([`one_run_per_policy`]).
    pub rows: &'a [EventRow],
    /// A scene's other cyclists (docs/model.md section 5a), each as `(t, x, y)` at its
    /// samples; none for an event.
    pub others: Vec<Vec<(f64, f64, f64)>>,
}

/// Draws `picture` to `path` (PNG or SVG).
/// The human's row, for each learned policy the row of the run `seed(policy)` (when it has
/// one; otherwise its lowest seed), and each user's policy's row: the picture draws one
/// trajectory per policy. A
/// filtered policy's row is the one filtered by the value function the trajectories are
/// drawn with (the rows' first yardstick).
pub fn one_run_per_policy(rows: Vec<EventRow>, seed: impl Fn(EvalPolicy) -> Option<u64>) -> Vec<EventRow> {
    let drawn_by = rows.first().and_then(|r| r.scores.first()).map(|s| s.scored_by);
    let mut out: Vec<EventRow> = Vec::new();
    for policy in EvalPolicy::present_in(&rows) {
        let runs: Vec<&EventRow> =
            rows.iter().filter(|r| r.policy == policy && r.filtered_by.is_none_or(|f| Some(f) == drawn_by)).collect();
        let wanted = seed(policy);
        let pick =
            runs.iter().find(|r| wanted.is_some() && r.seed == wanted).or_else(|| runs.iter().min_by_key(|r| r.seed));
        out.extend(pick.map(|r| (*r).clone()));
    }
    out
}

pub fn render_event(path: &Path, picture: &EventPicture<'_>) -> Result<()> {
    match ImageFormat::from_path(path) {
        Some(ImageFormat::Png) => super::write_png(path, SIZE, |root| draw(root, picture)),
        Some(ImageFormat::Svg) => draw(SVGBackend::new(path, SIZE).into_drawing_area(), picture),
        None => bail!("{}: the file name must end in .png or .svg", path.display()),
    }
}

const SIZE: (u32, u32) = (1100, 520);

/// A track: whose (a policy, or the cyclist for `None`) and its points `(t, x, y)`.
type Track = (Option<EvalPolicy>, Vec<(f64, f64, f64)>);

/// The colour and legend of a track; `k`: a user's policy's place among the users' policies
/// drawn (each gets its own colour, up to four).
fn style(policy: Option<EvalPolicy>, k: usize) -> (RGBColor, String) {
    let (colour, name) = match policy {
        None => (RGBColor(230, 120, 0), "cyclist"),
        Some(EvalPolicy::Human) => (RGBColor(60, 60, 60), "human driver"),
        Some(EvalPolicy::Fisac19) => (RGBColor(33, 102, 172), "Fisac '19 (DQN, V_nominal)"),
        Some(EvalPolicy::Fisac19Filtered) => (RGBColor(118, 42, 131), "Fisac '19 + HJ safety filter"),
        Some(EvalPolicy::Ours) => (RGBColor(178, 24, 43), "ours (DQN, V_comfort)"),
        Some(EvalPolicy::OursFiltered) => (RGBColor(27, 120, 55), "ours + HJ safety filter"),
        Some(EvalPolicy::Custom(label)) => {
            const PALETTE: [RGBColor; 4] =
                [RGBColor(140, 81, 10), RGBColor(1, 133, 113), RGBColor(197, 27, 125), RGBColor(90, 90, 160)];
            return (PALETTE[k % PALETTE.len()], label.as_str().to_owned());
        }
    };
    (colour, name.to_owned())
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, p: &EventPicture<'_>) -> Result<()>
where
    DB::ErrorType: 'static,
{
    ensure_font();
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    let human = p.rows.iter().find(|r| r.policy == EvalPolicy::Human);
    let Some(human) = human else { bail!("the event has no human-driver row") };
    // Tracks: (policy or cyclist, points (t, x, y)).
    let mut tracks: Vec<Track> = vec![(None, human.trajectory.iter().map(|q| (q[0], q[3], q[4])).collect())];
    for r in p.rows {
        tracks.push((Some(r.policy), r.trajectory.iter().map(|q| (q[0], q[1], q[2])).collect()));
    }
    let others = p.others.iter().flatten();
    let xs =
        tracks.iter().flat_map(|(_, t)| t.iter().map(|q| q.1)).chain(others.clone().map(|q| q.1)).chain([p.goal_x]);
    let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    let ys = tracks
        .iter()
        .flat_map(|(_, t)| t.iter().map(|q| q.2))
        .chain(others.map(|q| q.2))
        .chain([p.road.right_line, p.road.left_limit]);
    let (y0, y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
    let (px, py) = (0.03 * (x1 - x0).max(1.0), 0.08 * (y1 - y0).max(1.0));
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(&p.title, (FAMILY, 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("along the road x [m]")
        .y_desc("left of lane centre y [m]")
        .label_style((FAMILY, 13))
        .draw()
        .map_err(err)?;
    for (y, label) in [(p.road.left_line, "lane lines"), (p.road.right_line, ""), (p.road.left_limit, "road edge")] {
        let line = chart
            .draw_series(DashedLineSeries::new(vec![(x0 - px, y), (x1 + px, y)], 8, 5, RGBColor(150, 150, 150).into()))
            .map_err(err)?;
        if !label.is_empty() {
            line.label(label).legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RGBColor(150, 150, 150)));
        }
    }
    let users: Vec<EvalPolicy> =
        tracks.iter().filter_map(|(p, _)| *p).filter(|p| matches!(p, EvalPolicy::Custom(_))).collect();
    for (policy, pts) in &tracks {
        let k = policy.and_then(|p| users.iter().position(|u| *u == p)).unwrap_or(0);
        let (colour, name) = style(*policy, k);
        let line: Vec<(f64, f64)> = pts.iter().map(|q| (q.1, q.2)).collect();
        chart
            .draw_series(LineSeries::new(line, colour.stroke_width(2)))
            .map_err(err)?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2)));
        // Dots at whole seconds: the same instants on every track.
        let dots = pts
            .iter()
            .filter(|q| (q.0 - q.0.round()).abs() < 1e-6)
            .map(|q| Circle::new((q.1, q.2), 4, colour.filled()));
        chart.draw_series(dots).map_err(err)?;
        if let Some(first) = pts.first() {
            chart
                .draw_series([Text::new("*", (first.1, first.2), (FAMILY, 34).into_font().color(&colour))])
                .map_err(err)?;
        }
    }
    draw_others(&mut chart, &p.others).map_err(err)?;
    let goal_y = human.trajectory.last().map_or(0.0, |q| q[2]);
    chart
        .draw_series([Circle::new((p.goal_x, goal_y), 9, ShapeStyle::from(&BLACK).stroke_width(2))])
        .map_err(err)?
        .label("goal (circle); start: star; dots every 1 s")
        .legend(|(x, y)| Circle::new((x + 8, y), 5, ShapeStyle::from(&BLACK).stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 12))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// A scene's other cyclists: each track in a lighter shade of the cyclist's colour, dots at
/// whole seconds of the scene's clock, a star where it was first seen; one legend entry.
fn draw_others<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    others: &[Vec<(f64, f64, f64)>],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let colour = RGBColor(240, 170, 60);
    for (k, pts) in others.iter().enumerate() {
        let line = chart.draw_series(LineSeries::new(pts.iter().map(|q| (q.1, q.2)), colour.stroke_width(2)))?;
        if k == 0 {
            line.label("the scene's other cyclists")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2)));
        }
        let dots = pts
            .iter()
            .filter(|q| (q.0 - q.0.round()).abs() < 1e-6)
            .map(|q| Circle::new((q.1, q.2), 4, colour.filled()));
        chart.draw_series(dots)?;
        if let Some(first) = pts.first() {
            chart.draw_series([Text::new("*", (first.1, first.2), (FAMILY, 34).into_font().color(&colour))])?;
        }
    }
    Ok(())
}
