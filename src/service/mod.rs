//! The HTTP service (docs/architecture.md): axum on tokio, artifacts verified before the port is bound,
//! one error body, Prometheus metrics, an OpenAPI document generated from the handlers and
//! interactive docs that need no internet access.

pub mod api;
pub mod auth;
pub mod batcher;
pub mod edge;
pub mod error;
pub mod extract;
pub mod infer;
pub mod jobs;
pub mod metrics;
pub mod openapi;
pub mod partial;
pub mod reload;
pub mod server;
pub mod state;
pub use crate::settings::service as settings;
pub use settings::{BatchingConfig, ProbeLimits, ServiceConfig};

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use axum::Router;
use axum::error_handling::HandleErrorLayer;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::response::IntoResponse;
use axum::routing::get;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use utoipa_swagger_ui::SwaggerUi;

use self::error::{ApiError, ErrorCode};
use self::state::{AppState, Shared};
use crate::config::Config;

/// The OpenAPI document as pretty JSON (what `openapi/openapi.json` holds).
pub fn openapi_json(config: &crate::config::Config) -> String {
    serde_json::to_string_pretty(&openapi::for_config(config)).expect("the OpenAPI document serialises")
}

async fn fallback() -> ApiError {
    ApiError::not_found("no such endpoint; see /docs")
}

async fn method_not_allowed() -> ApiError {
    ApiError::method_not_allowed()
}

async fn timeout_error(err: tower::BoxError) -> axum::response::Response {
    if err.is::<tower::timeout::error::Elapsed>() {
        ApiError::new(StatusCode::SERVICE_UNAVAILABLE, ErrorCode::Timeout, "request timed out", None).into_response()
    } else {
        ApiError::internal("request", err).into_response()
    }
}

fn panic_response(_: Box<dyn std::any::Any + Send + 'static>) -> axum::response::Response {
    ApiError::internal("request handler", "panicked").into_response()
}

/// Every documented endpoint, each served and documented from this one list: the
/// endpoints anyone may call, and those behind the token check (the jobs; the check passes
/// their reads through). An endpoint cannot be served undocumented, nor documented unserved.
pub(crate) fn endpoints() -> (OpenApiRouter<Shared>, OpenApiRouter<Shared>) {
    let open = OpenApiRouter::new()
        .routes(routes!(api::safety::value, api::safety::value_get))
        .routes(routes!(api::safety::values))
        .routes(routes!(api::safety::trajectory))
        .routes(routes!(api::value_functions::index))
        .routes(routes!(api::value_functions::npy))
        .routes(routes!(api::comfort::classify))
        .routes(routes!(api::actions::recommend))
        .routes(routes!(api::actions::recommendations))
        .routes(routes!(api::scenes::recommend))
        .routes(routes!(api::scenes::value))
        .routes(routes!(api::scenes::values))
        .routes(routes!(api::events::list))
        .routes(routes!(api::events::get))
        .routes(routes!(api::ops::artifacts))
        .routes(routes!(api::sets::list))
        .routes(routes!(api::evaluations::list))
        .routes(routes!(api::evaluations::get))
        .routes(routes!(api::pictures::value_slice))
        .routes(routes!(api::pictures::time_to_unsafe))
        .routes(routes!(api::pictures::event))
        .routes(routes!(api::ops::healthz))
        .routes(routes!(api::ops::readyz))
        .routes(routes!(api::ops::metrics));
    let guarded = OpenApiRouter::new()
        .routes(routes!(api::jobs::submit, api::jobs::list))
        .routes(routes!(api::jobs::get))
        .routes(routes!(api::jobs::results))
        .routes(routes!(api::jobs::cancel))
        .routes(routes!(api::sets::reload));
    (open, guarded)
}

/// The router with every endpoint and middleware.
pub fn router(state: Shared) -> Router {
    let s = &state.config.service;
    let (open, guarded) = endpoints();
    let guarded = guarded.route_layer(axum::middleware::from_fn_with_state(
        state.token.as_deref().map(std::sync::Arc::<str>::from),
        auth::require_token,
    ));
    let (api, _) = open.merge(guarded).split_for_parts();
    // Beside the API: the dashboard, the document itself and its interactive docs.
    let pages = Router::new()
        .route("/", get(api::dashboard::page))
        .route("/dashboard.js", get(api::dashboard::script))
        .route("/dashboard-errors.js", get(api::dashboard::errors))
        .route("/openapi.json", {
            let doc = openapi_json(&state.config);
            get(move || async move { ([(axum::http::header::CONTENT_TYPE, "application/json")], doc) })
        });
    let docs = SwaggerUi::new("/docs").url("/docs/openapi.json", openapi::typed(&state.config));
    Router::new()
        .merge(api)
        .merge(pages)
        .merge(docs)
        .fallback(fallback)
        .method_not_allowed_fallback(method_not_allowed)
        // Around each handler: panics caught, the request timeout, the body limit.
        .layer(
            ServiceBuilder::new()
                .layer(CatchPanicLayer::custom(panic_response))
                .layer(HandleErrorLayer::new(timeout_error))
                .timeout(Duration::from_secs_f64(s.request_timeout))
                .layer(DefaultBodyLimit::max(s.max_body_bytes)),
        )
        // The edge's refusals (an oversized Content-Length, a foreign Host) before anything.
        .layer(axum::middleware::from_fn_with_state(state.clone(), edge::check_request))
        // Outside all of those: every answer, timeouts and refusals included, is counted and
        // logged.
        .layer(axum::middleware::from_fn_with_state(state.metrics.clone(), metrics::track))
        .layer(
            ServiceBuilder::new()
                .layer(axum::middleware::from_fn(edge::sanitize_request_id))
                .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
                // Its spans only: the access log (`metrics::track`) says every answer's status
                // once, and a failure of the server is logged where it happens (a 503 for a
                // part still being computed is no error of the server).
                .layer(TraceLayer::new_for_http().on_failure(()))
                .layer(PropagateRequestIdLayer::x_request_id()),
        )
        .layer(tower::util::option_layer(cors(&s.cors_origins)))
        .with_state(state)
}

/// CORS for the configured origins (checked by the configuration); none: no CORS layer at
/// all (no CORS headers, preflights answered like any other OPTIONS request).
fn cors(origins: &[String]) -> Option<tower_http::cors::CorsLayer> {
    use axum::http::{HeaderValue, Method, header};
    use tower_http::cors::{AllowOrigin, CorsLayer};
    let list: Vec<HeaderValue> = origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()).collect();
    if list.is_empty() {
        return None;
    }
    let layer = CorsLayer::new()
        .allow_origin(AllowOrigin::list(list))
        .allow_methods([Method::GET, Method::POST])
        .allow_headers([header::CONTENT_TYPE, header::AUTHORIZATION])
        .expose_headers([header::LOCATION, header::RETRY_AFTER, header::HeaderName::from_static("x-request-id")])
        .max_age(Duration::from_secs(600));
    Some(layer)
}

/// Refuses to serve on an address other than loopback without a token, unless told to: an
/// open write API on a network is a decision, not a default.
pub fn check_exposure(bind: &str, has_token: bool, allow_unauthenticated: bool) -> Result<()> {
    use std::net::ToSocketAddrs;
    let addrs: Vec<SocketAddr> = bind.to_socket_addrs().with_context(|| format!("resolving `{bind}`"))?.collect();
    let exposed = addrs.iter().any(|a| !a.ip().is_loopback());
    if exposed && !has_token && !allow_unauthenticated {
        anyhow::bail!(
            "refusing to serve on {bind} (not loopback) without a token: set CYCLESAFE_TOKEN, which writes then need, \
             or pass --allow-unauthenticated (CYCLESAFE_ALLOW_UNAUTHENTICATED=true) to serve it open"
        );
    }
    Ok(())
}

/// Loads everything, binds `bind`, logs "ready", serves until SIGINT or SIGTERM.
pub async fn serve(config: Config, bind: &str) -> Result<()> {
    // First: as PID 1 in a container, a SIGTERM without a handler would be ignored.
    let shutdown = shutdown_signal()?;
    crate::app::jobs::JobKind::named(&config.service.job_kinds)
        .map_err(|e| anyhow::anyhow!("key `service.job_kinds`: {e}"))?;
    let state = Arc::new(AppState::load(config).await?);
    let listener = tokio::net::TcpListener::bind(bind).await.with_context(|| format!("binding {bind}"))?;
    let addr: SocketAddr = listener.local_addr()?;
    tracing::info!("ready: listening on http://{addr}");
    println!("listening on http://{addr}");
    let (stop_jobs, jobs_stopped) = tokio::sync::watch::channel(false);
    let runner = start_background(state.clone(), &addr.to_string(), jobs_stopped);
    let app = router(state.clone());
    let s = &state.config.service;
    let limits = server::ConnectionLimits {
        max_connections: s.max_connections,
        header_read_timeout: Duration::from_secs_f64(s.header_read_timeout),
    };
    server::serve(listener, app, limits, shutdown).await?;
    // A running job is handed back to the queue at its next safe point; one that does not
    // reach it within the grace is left `processing`: queued again at the next start (SQLite)
    // or taken over by another replica when its lease expires (PostgreSQL). Imports and
    // evaluation runs write in one transaction, so stopping mid-way loses nothing.
    let _ = stop_jobs.send(true);
    let mut runner = runner;
    if tokio::time::timeout(Duration::from_secs(10), &mut runner).await.is_err() {
        runner.abort();
        let _ = runner.await;
    }
    if let Err(e) = crate::store::replicas::deregister(&state.store, &state.replica).await {
        tracing::warn!("cannot remove this replica's record: {e}");
    }
    tracing::info!("shut down: in-flight requests drained");
    if let Ok(state) = Arc::try_unwrap(state) {
        state.store.close().await;
    }
    Ok(())
}

/// Starts the job runner, recording this replica (serving on `address`) in the store, and
/// with `service.follow_artifacts`, or while the served set lacks parts, the follower of
/// published sets; both stop once `shutdown` turns true.
pub fn start_background(
    state: Shared,
    address: &str,
    shutdown: tokio::sync::watch::Receiver<bool>,
) -> tokio::task::JoinHandle<()> {
    let follows = state.config.service.follow_artifacts || !state.current().is_complete();
    let follower = follows.then(|| tokio::spawn(reload::follow(state.clone(), shutdown.clone())));
    let runner = jobs::run(state, address.to_owned(), shutdown);
    tokio::spawn(async move {
        runner.await;
        if let Some(follower) = follower {
            let _ = follower.await;
        }
    })
}

/// Resolves at SIGINT or SIGTERM. On unix the handlers are installed when this is called,
/// not when the future is first polled (axum polls it on a task of its own, later): called
/// before "listening" is printed, a signal that arrives the moment after still shuts down
/// gracefully instead of killing the process. (Elsewhere, Ctrl-C registers at first poll.)
pub(crate) fn shutdown_signal() -> Result<impl std::future::Future<Output = ()>> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut interrupt = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
        let mut terminate = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
        Ok(async move {
            tokio::select! {
                _ = interrupt.recv() => {},
                _ = terminate.recv() => {},
            }
            tracing::info!("shutdown signal received");
        })
    }
    #[cfg(not(unix))]
    Ok(async {
        let _ = tokio::signal::ctrl_c().await;
        tracing::info!("shutdown signal received");
    })
}

#[cfg(all(test, unix))]
mod tests {
    use std::time::Duration;

    #[tokio::test]
    async fn a_sigterm_between_registration_and_the_first_poll_is_not_lost() {
        let shutdown = super::shutdown_signal().expect("handlers installed");
        // SAFETY: raise(3) with a valid signal number; the handler installed above takes it
        // (without one, SIGTERM's default action would end this test process).
        assert_eq!(unsafe { libc::raise(libc::SIGTERM) }, 0);
        tokio::time::timeout(Duration::from_secs(10), shutdown).await.expect("the signal was seen");
    }
}
