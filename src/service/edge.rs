//! What a request must be before any handler sees it (docs/architecture.md, "The HTTP
//! edge"):
//!
//! - a `Content-Length` above `service.max_body_bytes` is refused at once (413), before the
//!   body is waited for;
//! - without a token, the server answers only requests addressed to it by a loopback name
//!   (`localhost`, `127.0.0.1`, `[::1]`) or a name in `service.allowed_hosts`: a page in the
//!   user's browser cannot reach it through a DNS name of its own (DNS rebinding);
//! - a client's `x-request-id` is kept only when it is short and plain (at most 64 of
//!   `A-Z a-z 0-9 . _ : -`): anything else (long, with spaces or quotes that would forge log
//!   fields) is replaced by a fresh id.

use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::{ApiError, ErrorCode};
use super::state::Shared;

/// Longest client request id kept [bytes].
pub const REQUEST_ID_MAX: usize = 64;

/// Whether a client's request id is kept as sent.
pub fn plain_request_id(id: &HeaderValue) -> bool {
    let b = id.as_bytes();
    (1..=REQUEST_ID_MAX).contains(&b.len()) && b.iter().all(|c| c.is_ascii_alphanumeric() || b"._:-".contains(c))
}

/// Drops a request id that is not plain, so that the next layer makes a fresh one.
pub async fn sanitize_request_id(mut request: Request, next: Next) -> Response {
    if request.headers().get("x-request-id").is_some_and(|v| !plain_request_id(v)) {
        request.headers_mut().remove("x-request-id");
    }
    next.run(request).await
}

/// The host part of a `Host` header value (`name`, `1.2.3.4`, `::1`), lowercase.
fn host_of(value: &str) -> String {
    let value = value.trim();
    let host = match value.strip_prefix('[') {
        Some(rest) => rest.split(']').next().unwrap_or(""),
        None => value.rsplit_once(':').filter(|(_, port)| port.parse::<u16>().is_ok()).map_or(value, |(h, _)| h),
    };
    host.trim_end_matches('.').to_ascii_lowercase()
}

/// Whether `host` (as [`host_of`] gives it) is loopback or allowed.
pub fn host_allowed(host: &str, allowed: &[String]) -> bool {
    host == "localhost"
        || host.ends_with(".localhost")
        || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
        || allowed.iter().any(|a| a == "*" || a.eq_ignore_ascii_case(host))
}

/// Refuses an oversized `Content-Length` and, without a token, a foreign `Host`.
pub async fn check_request(State(state): State<Shared>, request: Request, next: Next) -> Response {
    let max = state.config.service.max_body_bytes;
    let declared = request.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    if declared.is_some_and(|n| n > max as u64) {
        let detail =
            format!("the body declares {} bytes, more than service.max_body_bytes ({max})", declared.unwrap_or(0));
        return ApiError::new(StatusCode::PAYLOAD_TOO_LARGE, ErrorCode::PayloadTooLarge, detail, None).into_response();
    }
    if state.token.is_none() {
        let host = request.headers().get(header::HOST).and_then(|v| v.to_str().ok()).map(host_of);
        if let Some(host) = host.filter(|h| !host_allowed(h, &state.config.service.allowed_hosts)) {
            let detail = format!(
                "this server has no token and answers only loopback names and service.allowed_hosts, not `{host}`"
            );
            return ApiError::new(StatusCode::FORBIDDEN, ErrorCode::Forbidden, detail, None).into_response();
        }
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_are_read_with_or_without_a_port() {
        assert_eq!(host_of("localhost:8080"), "localhost");
        assert_eq!(host_of("127.0.0.1"), "127.0.0.1");
        assert_eq!(host_of("[::1]:8080"), "::1");
        assert_eq!(host_of("Evil.Example.:80"), "evil.example");
        let none: Vec<String> = Vec::new();
        for ok in ["localhost", "app.localhost", "127.0.0.1", "127.3.4.5", "::1"] {
            assert!(host_allowed(ok, &none), "{ok}");
        }
        for bad in ["evil.example", "10.0.0.1", "localhost.evil.example", "0.0.0.0", ""] {
            assert!(!host_allowed(bad, &none), "{bad}");
        }
        assert!(host_allowed("cyclesafe.internal", &["Cyclesafe.Internal".to_owned()]));
        assert!(host_allowed("anything", &["*".to_owned()]));
    }

    #[test]
    fn only_short_plain_request_ids_are_kept() {
        let id = |s: &str| HeaderValue::from_str(s).unwrap();
        assert!(plain_request_id(&id("a1b2-c3.d4_e5:f6")));
        assert!(plain_request_id(&id(&"x".repeat(64))));
        assert!(!plain_request_id(&id(&"x".repeat(65))));
        assert!(!plain_request_id(&id("two words")));
        assert!(!plain_request_id(&id("quote\"d")));
        assert!(!plain_request_id(&id("")));
    }
}
