//! The value functions themselves: an index with each one's grid, and each array as `.npy`
//! (the bytes of the loaded artifact; its sha256 is the ETag).

use axum::Json;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use ndarray_npy::WriteNpyExt;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::reach::ValueFunctionName;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;

/// One axis of a value function's grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct GridAxis {
    /// `dx`, `dv`, `dy` (the paper's game) or `dx`, `vc`, `dy`, `v` (the game with the
    /// vehicle's speed).
    pub name: String,
    /// Its unit.
    pub unit: String,
    /// The first node's coordinate.
    pub min: f64,
    /// The last node's coordinate.
    pub max: f64,
    /// Nodes (evenly spaced from `min` to `max`).
    pub nodes: usize,
}

/// One value function as served.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ValueFunctionInfo {
    /// `nominal` or `comfort`.
    pub name: String,
    /// The game it solves: `speed-4d` (axes dx, vc, dy, v) or `paper-3d` (dx, dv, dy).
    pub game: String,
    /// The array's shape, axis by axis.
    pub shape: Vec<usize>,
    /// `float32`, C order.
    pub dtype: String,
    /// The grid, axis by axis, in the array's order.
    pub axes: Vec<GridAxis>,
    /// sha256 of the `.npy` bytes (the ETag of the download).
    pub sha256: String,
    /// Where to download the `.npy`.
    pub href: String,
}

/// The loaded value functions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ValueFunctionIndex {
    /// Nominal first.
    pub value_functions: Vec<ValueFunctionInfo>,
    /// The configured value functions the served set lacks while they are computed (`comfort`).
    pub missing: Vec<String>,
}

/// The loaded value functions with their grids.
#[utoipa::path(get, path = "/v1/value-functions", tag = "safety", operation_id = "value_functions",
    responses((status = 200, description = "The loaded value functions, their grids and hashes", body = ValueFunctionIndex)))]
pub async fn index(State(state): State<Shared>) -> Json<ValueFunctionIndex> {
    let served = state.current();
    let value_functions = served
        .models
        .values
        .iter()
        .map(|v| {
            let grid = v.value.grid();
            let model = v.value.model();
            ValueFunctionInfo {
                name: v.meta.name.as_str().into(),
                game: model.game_name().into(),
                shape: grid.shape().to_vec(),
                dtype: "float32".into(),
                axes: model
                    .axis_names()
                    .iter()
                    .zip(model.axis_units())
                    .zip(&grid.axes)
                    .map(|((name, unit), a)| GridAxis {
                        name: (*name).into(),
                        unit: (*unit).into(),
                        min: a.min,
                        max: a.max,
                        nodes: a.nodes,
                    })
                    .collect(),
                sha256: v.meta.npy_sha256.clone(),
                href: format!("/v1/value-functions/{}", v.meta.name.as_str()),
            }
        })
        .collect();
    let missing = crate::reach::ValueFunctionName::ALL
        .into_iter()
        .filter(|n| served.lacks(&crate::artifact::value_part(*n)))
        .map(|n| n.as_str().to_owned())
        .collect();
    Json(ValueFunctionIndex { value_functions, missing })
}

/// One value function as a NumPy `.npy` array (float32, shaped like its grid, C order); the
/// grid is in `GET /v1/value-functions` and in the `X-Grid` header
/// (`dx=min:max:nodes; vc=...; dy=...; v=...`, the game's axes in the array's order).
#[utoipa::path(get, path = "/v1/value-functions/{name}", tag = "safety", operation_id = "value_function_npy",
    params(("name" = String, Path, description = "nominal or comfort")),
    responses(
        (status = 200, description = "The array as .npy (NumPy format 1.0)"),
        (status = 404, description = "No such value function is loaded", body = ErrorBody),
        (status = 503, description = "The served set lacks it while it is computed (`Retry-After`)", body = ErrorBody),
    ))]
pub async fn npy(State(state): State<Shared>, Path(name): Path<String>) -> Result<Response, ApiError> {
    let served = state.current();
    let unknown = || ApiError::not_found(format!("no value function `{name}` is loaded"));
    let loaded = match name.parse::<ValueFunctionName>() {
        Ok(n) => state.served_value(&served, n, unknown)?,
        Err(_) => return Err(unknown()),
    };
    let mut bytes = Vec::new();
    loaded.value.values().write_npy(&mut bytes).map_err(|e| ApiError::internal("encoding the array", e))?;
    let grid: Vec<String> = loaded
        .value
        .model()
        .axis_names()
        .iter()
        .zip(&loaded.value.grid().axes)
        .map(|(n, a)| format!("{n}={}:{}:{}", a.min, a.max, a.nodes))
        .collect();
    let file = format!("attachment; filename=\"value_{}.npy\"", loaded.meta.name.as_str());
    Ok((
        [
            (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
            (header::CONTENT_DISPOSITION, file),
            (header::ETAG, format!("\"{}\"", loaded.meta.npy_sha256)),
            (header::HeaderName::from_static("x-grid"), grid.join("; ")),
        ],
        bytes,
    )
        .into_response())
}
