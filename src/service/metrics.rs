//! Prometheus metrics: request counts and latencies by method and route template (bounded
//! labels: standard methods or `other`, `MatchedPath` or `unmatched`), model inference time, jobs by state and by replica (read from the
//! store at every scrape), finished and claimed jobs, the replica's identity, and each model queue's depth, batch sizes,
//! waiting times and refusals.

use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use prometheus::{Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGaugeVec, Opts, Registry, TextEncoder};

/// The service's metrics.
pub struct Metrics {
    registry: Registry,
    /// The conventional `process_*` metrics (CPU, memory, open files, start time), without
    /// the `cyclesafe_` prefix, as exporters name them.
    process: Registry,
    requests: IntCounterVec,
    latency: HistogramVec,
    /// Inference / interpolation time by model.
    pub inference: HistogramVec,
    /// Jobs in the store by status.
    pub jobs: IntGaugeVec,
    /// Jobs finished by this process, by kind and status.
    pub jobs_finished: IntCounterVec,
    /// Jobs in the store by the replica that holds or last held them, and status.
    pub jobs_by_replica: IntGaugeVec,
    /// Jobs this process claimed.
    pub jobs_claimed: prometheus::IntCounter,
    /// This replica: its id, store backend and artifact set (value 1).
    pub replica_info: IntGaugeVec,
    /// The artifact set served (value 1).
    pub artifact_set_info: IntGaugeVec,
    /// Artifact-set reloads by outcome (`switched`, `unchanged`, `refused`).
    pub reloads: prometheus::IntCounterVec,
    /// Requests waiting in each model's queue.
    pub batch_queue_depth: IntGaugeVec,
    /// Rows per model call.
    pub batch_rows: HistogramVec,
    /// Time a request waited in its model's queue.
    pub batch_queue_seconds: HistogramVec,
    /// Requests refused because their model's queue was full.
    pub batch_rejected: IntCounterVec,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

fn counters(name: &str, help: &str, labels: &[&str]) -> IntCounterVec {
    IntCounterVec::new(Opts::new(name, help), labels).expect("valid metric")
}

fn gauges(name: &str, help: &str, labels: &[&str]) -> IntGaugeVec {
    IntGaugeVec::new(Opts::new(name, help), labels).expect("valid metric")
}

fn histograms(name: &str, help: &str, buckets: &[f64], labels: &[&str]) -> HistogramVec {
    HistogramVec::new(HistogramOpts::new(name, help).buckets(buckets.to_vec()), labels).expect("valid metric")
}

impl Metrics {
    /// Registers every metric.
    pub fn new() -> Self {
        let requests = counters(
            "http_requests_total",
            "HTTP requests by method, route and status",
            &["method", "route", "status"],
        );
        let latency = histograms(
            "http_request_duration_seconds",
            "HTTP request latency by method and route",
            &[0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0],
            &["method", "route"],
        );
        let inference = histograms(
            "inference_duration_seconds",
            "Model work per request by model",
            &[0.00001, 0.00005, 0.0001, 0.0005, 0.001, 0.005, 0.01, 0.05, 0.1, 0.5],
            &["model"],
        );
        let jobs = gauges("jobs", "Jobs in the store by status", &["status"]);
        let jobs_finished =
            counters("jobs_finished_total", "Jobs finished by this process, by kind and status", &["kind", "status"]);
        let jobs_by_replica = gauges(
            "jobs_by_replica",
            "Jobs in the store by the replica that holds or last held them, and status",
            &["replica", "status"],
        );
        let jobs_claimed =
            prometheus::IntCounter::new("jobs_claimed_total", "Jobs this process claimed").expect("valid metric");
        let replica_info = gauges(
            "replica_info",
            "This replica: its id, store backend and artifact set",
            &["replica", "store", "artifact_set"],
        );
        let artifact_set_info = gauges("artifact_set_info", "The artifact set this replica serves", &["set"]);
        let reloads = counters("artifact_reloads_total", "Artifact-set reloads by outcome", &["outcome"]);
        let batch_queue_depth = gauges("batch_queue_depth", "Requests waiting in a model's queue", &["model"]);
        let batch_rows = histograms(
            "batch_rows",
            "Rows per model call (requests batched together)",
            &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 1024.0, 4096.0],
            &["model"],
        );
        let batch_queue_seconds = histograms(
            "batch_queue_seconds",
            "Time a request waited in its model's queue",
            &[0.00001, 0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.25],
            &["model"],
        );
        let batch_rejected =
            counters("batch_rejected_total", "Requests refused (429) because a model's queue was full", &["model"]);
        let build_info = gauges(
            "build_info",
            "This build: version, target architecture and the vector kernels in use (value 1)",
            &["version", "arch", "kernels"],
        );
        build_info
            .with_label_values(&[env!("CARGO_PKG_VERSION"), std::env::consts::ARCH, crate::cpu::kernels().name()])
            .set(1);
        // Every kind and end shows from the start (0 until one happens), so that alerts on
        // them have a series to read.
        for &kind in crate::app::jobs::JobKind::ALL {
            for end in ["succeeded", "failed", "canceled"] {
                jobs_finished.with_label_values(&[kind.as_str(), end]);
            }
        }
        let metrics = Self {
            registry: Registry::new_custom(Some("cyclesafe".into()), None).expect("a valid prefix"),
            process: Registry::new(),
            requests,
            latency,
            inference,
            jobs,
            jobs_finished,
            jobs_by_replica,
            jobs_claimed,
            replica_info,
            artifact_set_info,
            reloads,
            batch_queue_depth,
            batch_rows,
            batch_queue_seconds,
            batch_rejected,
        };
        metrics.register(build_info);
        metrics
    }

    /// Registers every collector: the process's own, and ours with `build_info`.
    fn register(&self, build_info: IntGaugeVec) {
        self.process
            .register(Box::new(prometheus::process_collector::ProcessCollector::for_self()))
            .expect("one process collector");
        for c in [
            Box::new(build_info) as Box<dyn prometheus::core::Collector>,
            Box::new(self.requests.clone()),
            Box::new(self.latency.clone()),
            Box::new(self.inference.clone()),
            Box::new(self.jobs.clone()),
            Box::new(self.jobs_finished.clone()),
            Box::new(self.jobs_by_replica.clone()),
            Box::new(self.jobs_claimed.clone()),
            Box::new(self.replica_info.clone()),
            Box::new(self.artifact_set_info.clone()),
            Box::new(self.reloads.clone()),
            Box::new(self.batch_queue_depth.clone()),
            Box::new(self.batch_rows.clone()),
            Box::new(self.batch_queue_seconds.clone()),
            Box::new(self.batch_rejected.clone()),
        ] {
            self.registry.register(c).expect("metric names are unique");
        }
    }

    /// The text exposition format.
    pub fn render(&self) -> String {
        let mut out = Vec::new();
        let mut families = self.registry.gather();
        families.extend(self.process.gather());
        TextEncoder::new().encode(&families, &mut out).expect("text encoding cannot fail");
        String::from_utf8(out).unwrap_or_default()
    }
}

/// Middleware counting and timing every request.
pub async fn track(State(metrics): State<std::sync::Arc<Metrics>>, request: Request, next: Next) -> Response {
    let started = Instant::now();
    // Labels stay bounded whatever clients send: a method the API knows or `other`, a route
    // template or `unmatched`.
    let method = known_method(request.method());
    let route = request.extensions().get::<MatchedPath>().map_or("unmatched", |p| p.as_str()).to_owned();
    let request_id = request.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or_default().to_owned();
    let response = next.run(request).await;
    let status = response.status().as_u16();
    let elapsed = started.elapsed().as_secs_f64();
    metrics.requests.with_label_values(&[method, &route, &status.to_string()]).inc();
    metrics.latency.with_label_values(&[method, &route]).observe(elapsed);
    // The access log: one line per request.
    tracing::info!(
        target: "cyclesafe::access",
        method = %method,
        route = %route,
        status,
        latency_ms = format_args!("{:.3}", 1e3 * elapsed),
        request_id = %request_id,
        "request"
    );
    response
}

/// The label of a request method: one of the standard methods, or `other`.
fn known_method(m: &axum::http::Method) -> &'static str {
    use axum::http::Method;
    [
        (Method::GET, "GET"),
        (Method::POST, "POST"),
        (Method::PUT, "PUT"),
        (Method::DELETE, "DELETE"),
        (Method::HEAD, "HEAD"),
        (Method::OPTIONS, "OPTIONS"),
        (Method::PATCH, "PATCH"),
        (Method::TRACE, "TRACE"),
        (Method::CONNECT, "CONNECT"),
    ]
    .into_iter()
    .find(|(k, _)| k == m)
    .map_or("other", |(_, name)| name)
}
