//! The HTTP service (SERVICE.md): axum on tokio, artifacts verified before the port is bound,
//! one error body, Prometheus metrics, an OpenAPI document generated from the handlers and
//! interactive docs that need no internet access.

pub mod api;
pub mod auth;
pub mod error;
pub mod jobs;
pub mod metrics;
pub mod state;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use axum::Router;
use axum::error_handling::HandleErrorLayer;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::response::IntoResponse;
use axum::routing::{get, post};
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa_swagger_ui::SwaggerUi;

use self::error::{ApiError, ErrorBody};
use self::state::{AppState, Shared};
use crate::config::Config;

/// The OpenAPI document.
#[derive(OpenApi)]
#[openapi(
    info(title = "cyclesafe", description = "Safety values, comfort classification, action recommendations, evaluations and cyclist events for automated vehicles passing and following cyclists."),
    paths(
        api::safety::value, api::safety::values, api::comfort::classify, api::actions::recommend,
        api::actions::recommendations, api::events::list, api::events::get,
        api::jobs::submit, api::jobs::list, api::jobs::get, api::jobs::results, api::jobs::cancel,
        api::ops::artifacts, api::pictures::value_slice, api::pictures::event, api::ops::healthz, api::ops::readyz,
        api::ops::metrics
    ),
    components(schemas(ErrorBody)),
    tags(
        (name = "safety", description = "HJ safety values"),
        (name = "comfort", description = "Cyclist comfort"),
        (name = "actions", description = "Navigation policies (DQN) and the HJ safety filter"),
        (name = "events", description = "Cyclist events"),
        (name = "artifacts", description = "Loaded artifacts"),
        (name = "pictures", description = "Figures"),
        (name = "jobs", description = "Background jobs (persisted)"),
        (name = "operations", description = "Health and metrics"),
    )
)]
pub struct ApiDoc;

/// The OpenAPI document as pretty JSON (what `openapi/openapi.json` holds).
pub fn openapi_json() -> String {
    ApiDoc::openapi().to_pretty_json().expect("the OpenAPI document serialises")
}

async fn fallback() -> ApiError {
    ApiError::not_found("no such endpoint; see /docs")
}

async fn timeout_error(err: tower::BoxError) -> axum::response::Response {
    if err.is::<tower::timeout::error::Elapsed>() {
        (
            StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(ErrorBody { code: "timeout".into(), message: "request timed out".into(), field: None }),
        )
            .into_response()
    } else {
        ApiError::internal("request", err).into_response()
    }
}

fn panic_response(_: Box<dyn std::any::Any + Send + 'static>) -> axum::response::Response {
    ApiError::internal("request handler", "panicked").into_response()
}

/// The router with every endpoint and middleware.
pub fn router(state: Shared) -> Router {
    let s = &state.config.service;
    let api = Router::new()
        .route("/v1/safety/value", post(api::safety::value))
        .route("/v1/safety/values", post(api::safety::values))
        .route("/v1/comfort/classify", post(api::comfort::classify))
        .route("/v1/actions/recommend", post(api::actions::recommend))
        .route("/v1/actions/recommendations", post(api::actions::recommendations))
        .route("/v1/events", get(api::events::list))
        .route("/v1/events/{id}", get(api::events::get))
        .route("/v1/artifacts", get(api::ops::artifacts))
        .route("/v1/pictures/value-slice", get(api::pictures::value_slice))
        .route("/v1/pictures/event/{id}", get(api::pictures::event))
        .route("/healthz", get(api::ops::healthz))
        .route("/readyz", get(api::ops::readyz))
        .route("/metrics", get(api::ops::metrics))
        .route(
            "/openapi.json",
            get(|| async { ([(axum::http::header::CONTENT_TYPE, "application/json")], openapi_json()) }),
        );
    // State-changing endpoints; the token check passes reads through.
    let writes = Router::new()
        .route("/v1/jobs", post(api::jobs::submit).get(api::jobs::list))
        .route("/v1/jobs/{id}", get(api::jobs::get))
        .route("/v1/jobs/{id}/results", get(api::jobs::results))
        .route("/v1/jobs/{id}/cancel", post(api::jobs::cancel))
        .route_layer(axum::middleware::from_fn_with_state(state.clone(), auth::require_token));
    let docs = SwaggerUi::new("/docs").url("/docs/openapi.json", ApiDoc::openapi());
    Router::new()
        .merge(api)
        .merge(writes)
        .merge(docs)
        .fallback(fallback)
        .layer(axum::middleware::from_fn_with_state(state.clone(), metrics::track))
        .layer(
            ServiceBuilder::new()
                .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
                .layer(TraceLayer::new_for_http())
                .layer(PropagateRequestIdLayer::x_request_id())
                .layer(CatchPanicLayer::custom(panic_response))
                .layer(HandleErrorLayer::new(timeout_error))
                .timeout(Duration::from_secs_f64(s.request_timeout))
                .layer(DefaultBodyLimit::max(s.max_body_bytes)),
        )
        .with_state(state)
}

/// Loads everything, binds `bind`, logs "ready", serves until SIGINT or SIGTERM.
pub async fn serve(config: Config, bind: &str) -> Result<()> {
    let state = Arc::new(AppState::load(config).await?);
    let listener = tokio::net::TcpListener::bind(bind).await.with_context(|| format!("binding {bind}"))?;
    let addr: SocketAddr = listener.local_addr()?;
    tracing::info!("ready: listening on http://{addr}");
    println!("listening on http://{addr}");
    let runner = start_background(state.clone());
    let app = router(state.clone());
    axum::serve(listener, app).with_graceful_shutdown(shutdown_signal()).await?;
    // A job still running is left `processing` and queued again at the next start; imports
    // write in one transaction, so stopping mid-way loses nothing.
    runner.abort();
    let _ = runner.await;
    tracing::info!("shut down: in-flight requests drained");
    if let Ok(state) = Arc::try_unwrap(state) {
        state.store.close().await;
    }
    Ok(())
}

/// Starts the job runner.
pub fn start_background(state: Shared) -> tokio::task::JoinHandle<()> {
    let wake = state.job_wake.clone();
    tokio::spawn(jobs::run(state, wake))
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
    tracing::info!("shutdown signal received");
}
