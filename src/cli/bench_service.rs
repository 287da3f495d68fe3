//! `cyclesafe bench service`: a bounded loopback load test of the HTTP service. The server
//! runs in this process on 127.0.0.1 port 0 with the full middleware stack; keep-alive
//! HTTP/1.1 clients on the same cores send requests for a fixed time.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::config::Config;
use crate::service::{self, state::AppState};

/// One scenario: a path and a body.
struct Scenario {
    name: String,
    path: &'static str,
    body: String,
    /// Runs off the async runtime under the CPU semaphore: connections are capped at
    /// `service.max_inflight_cpu` so that the test measures throughput, not 429s.
    cpu_bound: bool,
}

/// Sends `request` over one connection until `deadline`; returns per-request latencies.
async fn client(
    addr: SocketAddr,
    request: Arc<Vec<u8>>,
    deadline: Instant,
    max_requests: usize,
) -> Result<Vec<Duration>> {
    let mut stream = TcpStream::connect(addr).await?;
    stream.set_nodelay(true)?;
    let mut latencies = Vec::new();
    let mut buf: Vec<u8> = Vec::with_capacity(1 << 16);
    let mut chunk = vec![0u8; 1 << 16];
    while Instant::now() < deadline && latencies.len() < max_requests {
        let started = Instant::now();
        stream.write_all(&request).await?;
        // Read one response: headers, then Content-Length bytes of body.
        let (header_end, length) = loop {
            if let Some(pos) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                let head = String::from_utf8_lossy(&buf[..pos]).to_ascii_lowercase();
                if !head.starts_with("http/1.1 200") {
                    bail!("unexpected response: {}", head.lines().next().unwrap_or(""));
                }
                let length = head
                    .lines()
                    .find_map(|l| l.strip_prefix("content-length:").map(|v| v.trim().parse::<usize>()))
                    .context("response without content-length")??;
                break (pos + 4, length);
            }
            let n = stream.read(&mut chunk).await?;
            if n == 0 {
                bail!("connection closed");
            }
            buf.extend_from_slice(&chunk[..n]);
        };
        while buf.len() < header_end + length {
            let n = stream.read(&mut chunk).await?;
            if n == 0 {
                bail!("connection closed mid-body");
            }
            buf.extend_from_slice(&chunk[..n]);
        }
        buf.drain(..header_end + length);
        latencies.push(started.elapsed());
    }
    Ok(latencies)
}

fn percentile(sorted: &[Duration], q: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Runs the load test: `connections` clients per scenario for `seconds` each, at most
/// `max_requests` requests per client.
pub fn run(config: &Config, connections: usize, seconds: f64, max_requests: usize) -> Result<()> {
    if !(1..=256).contains(&connections) || !(0.1..=60.0).contains(&seconds) {
        bail!("connections must be in [1, 256] and seconds in [0.1, 60]");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        super::bench::reset_peak_rss();
        let state = Arc::new(AppState::load(config.clone()).await?);
        let has_comfort = state.comfort_model.is_some();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let app = service::router(state);
        let server = tokio::spawn(async move { axum::serve(listener, app).await });
        let batch: Vec<String> = (0..1000)
            .map(|i| {
                format!(r#"{{"dx": {:.3}, "dv": -2.5, "dy": {:.3}}}"#, -15.0 + 0.05 * i as f64, -3.0 + 0.006 * i as f64)
            })
            .collect();
        let mut scenarios = vec![
            Scenario {
                name: "single value".into(),
                path: "/v1/safety/value",
                body: r#"{"state": {"dx": 12.0, "dv": -3.0, "dy": 1.5}}"#.into(),
                cpu_bound: false,
            },
            Scenario {
                name: "batch of 1000 values".into(),
                path: "/v1/safety/values",
                body: format!(r#"{{"function": "nominal", "states": [{}]}}"#, batch.join(",")),
                cpu_bound: true,
            },
        ];
        if has_comfort {
            scenarios.push(Scenario {
                name: "classification (1 sample)".into(),
                path: "/v1/comfort/classify",
                body: r#"{"samples": [{"dx": 12.0, "dv": -3.0, "dy": 1.5, "da": -0.2}]}"#.into(),
                cpu_bound: true,
            });
        }
        let observation = r#"{"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}"#;
        for (name, filter) in [("recommendation (fisac19)", false), ("recommendation (fisac19 + filter)", true)] {
            scenarios.push(Scenario {
                name: name.into(),
                path: "/v1/actions/recommend",
                body: format!(r#"{{"policy": "fisac19", "filter": {filter}, "observation": {observation}}}"#),
                cpu_bound: true,
            });
        }
        println!(
            "service load test on {addr}: {connections} keep-alive connections, {seconds} s per scenario, loopback only"
        );
        println!();
        println!("| scenario | connections | requests | requests/s | p50 [ms] | p99 [ms] |");
        println!("|---|---:|---:|---:|---:|---:|");
        for s in &scenarios {
            let request = Arc::new(
                format!(
                    "POST {} HTTP/1.1\r\nHost: bench\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{}",
                    s.path,
                    s.body.len(),
                    s.body
                )
                .into_bytes(),
            );
            let started = Instant::now();
            let deadline = started + Duration::from_secs_f64(seconds);
            let clients = if s.cpu_bound { connections.min(config.service.max_inflight_cpu) } else { connections };
            let tasks: Vec<_> =
                (0..clients).map(|_| tokio::spawn(client(addr, request.clone(), deadline, max_requests))).collect();
            let mut all = Vec::new();
            for t in tasks {
                all.extend(t.await??);
            }
            let wall = started.elapsed().as_secs_f64();
            all.sort();
            if all.is_empty() {
                bail!("no request completed in {}", s.name);
            }
            println!(
                "| {} | {clients} | {} | {:.0} | {:.3} | {:.3} |",
                s.name,
                all.len(),
                all.len() as f64 / wall,
                percentile(&all, 0.5).as_secs_f64() * 1e3,
                percentile(&all, 0.99).as_secs_f64() * 1e3
            );
        }
        server.abort();
        let peak = super::bench::peak_rss_bytes().map_or("n/a".into(), |b| format!("{:.0} MiB", b as f64 / 1048576.0));
        println!();
        println!("peak RSS of the process (server and load generator): {peak}");
        Ok(())
    })
}
