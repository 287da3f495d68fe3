//! One module per resource.

pub mod actions;
pub mod comfort;
pub mod dashboard;
pub mod evaluations;
pub mod events;
pub mod jobs;
pub mod ops;
pub mod pictures;
pub mod safety;
pub mod scenes;
pub mod sets;
pub mod value_functions;

use crate::service::error::ApiError;

/// Checks a page request: `limit` in [1, 500] (default 50), `offset >= 0` (default 0).
pub(crate) fn page(limit: Option<i64>, offset: Option<i64>) -> Result<(i64, i64), ApiError> {
    let (limit, offset) = (limit.unwrap_or(50), offset.unwrap_or(0));
    if !(1..=500).contains(&limit) {
        return Err(ApiError::invalid("limit", "must be in [1, 500]"));
    }
    if offset < 0 {
        return Err(ApiError::invalid("offset", "must be >= 0"));
    }
    Ok((limit, offset))
}

/// Checks a batch's size: 1 to `max` items in `field`.
pub(crate) fn batch(field: &str, len: usize, max: usize) -> Result<(), ApiError> {
    if len == 0 {
        return Err(ApiError::invalid(field, "must hold at least one item"));
    }
    if len > max {
        return Err(ApiError::invalid(field, format!("at most {max} items per request, got {len}")));
    }
    Ok(())
}
