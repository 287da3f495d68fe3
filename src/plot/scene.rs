//! One moment of a navigation episode seen from above (the Python environment's
//! `render_mode="rgb_array"`): the road and its lines, the goal, the AV, the cyclists with
//! their collision discs, and the time and safety value in the caption. The view follows the
//! AV at one scale in both directions.

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{FAMILY, ensure_font};
use crate::nav::env::{AvState, Road};

/// What a picture of one moment shows.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The road.
    pub road: Road,
    /// Where the goal line is [m along the road].
    pub goal_x: f64,
    /// The AV.
    pub av: AvState,
    /// The cyclists' positions `(x, y)` [m]: one for an event, those seen of a scene.
    pub cyclists: Vec<[f64; 2]>,
    /// The collision radius [m].
    pub collision_radius: f64,
    /// Time since the start [s].
    pub time: f64,
    /// The safety value of the relative state [m], if known.
    pub value: Option<f64>,
    /// A short note for the caption (the event, how the episode ended).
    pub note: String,
}

/// Metres shown ahead of and behind the AV.
const AHEAD: f64 = 35.0;
const BEHIND: f64 = 15.0;
/// The vehicle's and the bicycle's footprints, length x width [m].
const CAR: (f64, f64) = (4.5, 1.8);
const BIKE: (f64, f64) = (1.8, 0.6);

/// The scene drawn into `width x height` RGB pixels, row by row (3 bytes per pixel).
pub fn render_rgb(scene: &Scene, width: u32, height: u32) -> Result<Vec<u8>> {
    anyhow::ensure!(width >= 64 && height >= 48, "a scene needs at least 64 x 48 pixels, not {width} x {height}");
    let mut buffer = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        draw(root, scene)?;
    }
    Ok(buffer)
}

/// The corners of a `length x width` footprint centred at `(x, y)`, turned by `yaw`.
fn footprint(x: f64, y: f64, (length, width): (f64, f64), yaw: f64) -> Vec<(f64, f64)> {
    let (s, c) = yaw.sin_cos();
    [(0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)]
        .iter()
        .map(|(a, b)| {
            let (u, v) = (a * length, b * width);
            (x + u * c - v * s, y + u * s + v * c)
        })
        .collect()
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, p: &Scene) -> Result<()>
where
    DB::ErrorType: 'static,
{
    ensure_font();
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    let (w, h) = root.dim_in_pixel();
    root.fill(&RGBColor(226, 233, 220)).map_err(err)?;
    let caption = 22u32.min(h / 4);
    let (top, area) = root.split_vertically(caption);
    // One scale both ways: the road's centre in the middle of the view.
    let (x0, x1) = (p.av.x - BEHIND, p.av.x + AHEAD);
    let metres_high = (x1 - x0) * f64::from(h - caption) / f64::from(w);
    let centre = 0.5 * (p.road.right_line + p.road.left_limit);
    let (y0, y1) = (centre - metres_high / 2.0, centre + metres_high / 2.0);
    let mut chart = ChartBuilder::on(&area).build_cartesian_2d(x0..x1, y0..y1).map_err(err)?;
    let road = Rectangle::new([(x0, p.road.right_line), (x1, p.road.left_limit)], RGBColor(96, 96, 96).filled());
    chart.draw_series(std::iter::once(road)).map_err(err)?;
    let white = RGBColor(245, 245, 245);
    for y in [p.road.right_line, p.road.left_limit] {
        chart.draw_series(LineSeries::new([(x0, y), (x1, y)], white.stroke_width(2))).map_err(err)?;
    }
    // The left lane line, dashed: 3 m painted, 6 m gap, fixed to the road.
    let first = (x0 / 9.0).floor() * 9.0;
    let dashes = (0..).map(|k| first + 9.0 * f64::from(k)).take_while(|x| *x < x1);
    let dash =
        |x: f64| PathElement::new(vec![(x, p.road.left_line), (x + 3.0, p.road.left_line)], white.stroke_width(2));
    chart.draw_series(dashes.map(dash)).map_err(err)?;
    if (x0..x1).contains(&p.goal_x) {
        let goal = [(p.goal_x, p.road.right_line), (p.goal_x, p.road.left_limit)];
        chart.draw_series(LineSeries::new(goal, RGBColor(60, 170, 60).stroke_width(3))).map_err(err)?;
    }
    for &[cx, cy] in &p.cyclists {
        let disc = (0..=48).map(|k| {
            let a = f64::from(k) / 48.0 * std::f64::consts::TAU;
            (cx + p.collision_radius * a.cos(), cy + p.collision_radius * a.sin())
        });
        chart.draw_series(LineSeries::new(disc, RGBColor(220, 60, 40).stroke_width(1))).map_err(err)?;
        chart.draw_series([Polygon::new(footprint(cx, cy, BIKE, 0.0), RGBColor(240, 140, 0).filled())]).map_err(err)?;
    }
    let car = Polygon::new(footprint(p.av.x, p.av.y, CAR, p.av.yaw), RGBColor(40, 100, 200).filled());
    chart.draw_series([car]).map_err(err)?;
    let value = p.value.map_or("V unknown".to_owned(), |v| format!("V = {v:.2} m"));
    let text = format!("t = {:.1} s   v = {:.1} m/s   {value}   {}", p.time, p.av.v, p.note);
    let size = f64::from(caption) * 0.6;
    top.draw(&Text::new(text, (6, (caption as i32 - size as i32) / 2), (FAMILY, size).into_font().color(&BLACK)))
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(av_x: f64, cyclist: [f64; 2]) -> Scene {
        Scene {
            road: Road { left_line: 1.75, right_line: -1.75, left_limit: 5.25 },
            goal_x: 60.0,
            av: AvState { x: av_x, y: 0.0, v: 10.0, yaw: 0.0 },
            cyclists: vec![cyclist],
            collision_radius: 1.0,
            time: 1.5,
            value: Some(2.0),
            note: "event 1".into(),
        }
    }

    /// The pixel of road point `(x, y)` in a `w x h` picture of `s` (the chart's mapping).
    fn pixel(s: &Scene, (w, h): (u32, u32), x: f64, y: f64) -> (usize, usize) {
        let caption = 22u32.min(h / 4);
        let span = AHEAD + BEHIND;
        let high = span * f64::from(h - caption) / f64::from(w);
        let centre = 0.5 * (s.road.right_line + s.road.left_limit);
        let col = (x - (s.av.x - BEHIND)) / span * f64::from(w);
        let row = f64::from(caption) + (centre + high / 2.0 - y) / high * f64::from(h - caption);
        (col as usize, row as usize)
    }

    fn rgb(buffer: &[u8], w: u32, (col, row): (usize, usize)) -> [u8; 3] {
        let i = 3 * (row * w as usize + col);
        [buffer[i], buffer[i + 1], buffer[i + 2]]
    }

    #[test]
    fn the_av_the_cyclist_and_the_road_are_where_the_scene_puts_them() {
        let (w, h) = (640, 240);
        let s = scene(10.0, [25.0, 0.5]);
        let img = render_rgb(&s, w, h).unwrap();
        assert_eq!(img.len(), (w * h * 3) as usize);
        assert_eq!(rgb(&img, w, pixel(&s, (w, h), 10.0, 0.0)), [40, 100, 200], "the AV at its centre");
        assert_eq!(rgb(&img, w, pixel(&s, (w, h), 25.0, 0.5)), [240, 140, 0], "the cyclist at its centre");
        assert_eq!(rgb(&img, w, pixel(&s, (w, h), 18.0, -1.0)), [96, 96, 96], "open road");
        assert_eq!(rgb(&img, w, pixel(&s, (w, h), 18.0, -3.0)), [226, 233, 220], "off the road");
        // The view follows the AV: moved 5 m on, the car is drawn at the same pixel.
        let later = scene(15.0, [25.0, 0.5]);
        assert_eq!(rgb(&render_rgb(&later, w, h).unwrap(), w, pixel(&later, (w, h), 15.0, 0.0)), [40, 100, 200]);
        assert!(render_rgb(&s, 10, 10).is_err());
        // Every cyclist of a scene is drawn.
        let scene_of_two = Scene { cyclists: vec![[25.0, 0.5], [35.0, -1.0]], ..s.clone() };
        let img = render_rgb(&scene_of_two, w, h).unwrap();
        for [x, y] in [[25.0, 0.5], [35.0, -1.0]] {
            assert_eq!(rgb(&img, w, pixel(&s, (w, h), x, y)), [240, 140, 0], "a cyclist at ({x}, {y})");
        }
    }
}
