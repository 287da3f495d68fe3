//! The comfort model: train (or reuse) the autoencoder on the store's events, export it,
//! load it through ONNX Runtime, and measure the comfort map it makes.

use anyhow::{Context, Result, bail};

use super::fingerprint;
use super::progress::{Progress, Report};
use crate::artifact::comfort_artifact::{check_comfort_meta, read_comfort_meta};
use crate::artifact::{self, ComfortModelMeta};
use crate::comfort::{ComfortMapReport, ComfortModel, train_comfort};
use crate::config::Config;
use crate::data::event::CyclistEvent;
use crate::reach::sets::Region;
use crate::reach::{DisturbanceField, Encounter, Grid, Model, Point, ValueFunction};
use crate::store::events::StoredEvent;

/// The comfort model: reused when its artifact matches the configuration and the events,
/// trained and written otherwise; loaded through ONNX Runtime either way.
pub fn ensure_comfort_model(
    config: &Config,
    nominal: &ValueFunction,
    splits: &[Vec<StoredEvent>; 3],
    force: bool,
    report: Report<'_>,
) -> Result<(ComfortModel, ComfortModelMeta)> {
    let dir = config.artifacts_dir();
    if splits[0].is_empty() || splits[1].is_empty() {
        bail!(
            "the store {} holds no training or validation events; run `cyclesafe data ensure` (synthetic) or \
             `cyclesafe data import-spmd DIR` first",
            config.store.url
        );
    }
    // The model learns from states labelled by the nominal value function: a new one (even
    // on the same configuration, say from a changed solver) makes a new model.
    let labels = artifact::read_meta(dir, crate::reach::ValueFunctionName::Nominal)
        .context("reading the nominal value function's sidecar, whose values label the comfort model's states")?
        .npy_sha256;
    let fp = format!("{}; labelled by V_nominal {labels}", fingerprint(splits));
    let reusable =
        !force && read_comfort_meta(dir).is_ok_and(|meta| check_comfort_meta(&meta, config, Some(&fp), dir).is_ok());
    if reusable && let Ok((model, meta)) = artifact::load_comfort_model(dir, config) {
        report(Progress::ComfortModel { dir, meta: &meta, fresh: false });
        return Ok((model, meta));
    }
    fn refs(v: &[StoredEvent]) -> Vec<&CyclistEvent> {
        v.iter().map(|e| &e.event).collect()
    }
    let ae = &config.comfort.autoencoder;
    let epochs = ae.epochs * ae.restarts.max(1);
    let trained = train_comfort(
        &config.comfort,
        nominal,
        &refs(&splits[0]),
        &refs(&splits[1]),
        &refs(&splits[2]),
        |epoch, _, loss| report(Progress::ComfortEpoch { epoch, epochs, loss }),
    )
    .context("training the comfort model")?;
    artifact::write_comfort_model(dir, config, &trained, &fp)?;
    let (model, meta) = artifact::load_comfort_model(dir, config)?;
    report(Progress::ComfortModel { dir, meta: &meta, fresh: true });
    Ok((model, meta))
}

/// The comfort map's figures: startled shares of the zone, the grid and the observed states
/// of every split, and the zone's support in the training states (and their mirror images).
pub fn measure_map(
    grid: &Grid,
    model: &Model,
    field: &DisturbanceField,
    zone: &Region,
    splits: &[Vec<StoredEvent>; 3],
) -> ComfortMapReport {
    let points = |events: &[StoredEvent], mirror: bool| -> Vec<Point> {
        events
            .iter()
            .flat_map(|e| e.event.samples.iter())
            .flat_map(|x| {
                let dys: &[f64] = if mirror { &[1.0, -1.0] } else { &[1.0] };
                dys.iter().map(move |&m| {
                    let e = Encounter::with_speed(
                        [x.dx, x.dv, x.dy * m],
                        x.host_speed.clamp(0.0, model.max_speed().unwrap_or(f64::MAX)),
                    );
                    grid_point(model, &e)
                })
            })
            .collect()
    };
    let observed: Vec<Point> = splits.iter().flat_map(|s| points(s, false)).collect();
    let training = points(&splits[0], true);
    let startled = match field {
        DisturbanceField::Uniform(_) => ndarray::ArrayD::zeros(ndarray::IxDyn(&grid.shape())),
        DisturbanceField::PerNode { index, .. } => index.clone(),
    };
    ComfortMapReport::measure(grid, |s| model.relative(s), startled.view(), zone, &observed, &training)
}

/// The grid coordinates of `e` in `model`'s game (`(dx, v_c, dy, v)` with speed).
fn grid_point(model: &Model, e: &Encounter) -> Point {
    let mut p = [0.0; crate::reach::MAX_DIM];
    match model {
        Model::Paper { .. } => p[..3].copy_from_slice(&[e.dx, e.dv, e.dy]),
        Model::Speed { .. } => {
            let v = e.speed.unwrap_or(0.0);
            p[..4].copy_from_slice(&[e.dx, e.dv + v, e.dy, v]);
        }
    }
    p
}
