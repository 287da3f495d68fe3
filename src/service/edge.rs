//! What a request must be before any handler sees it (docs/architecture.md, "The HTTP
//! edge"):
//!
//! - a `Content-Length` above `service.max_body_bytes` is refused at once (413), before the
//!   body is waited for;
//! - without a token, the server answers only requests addressed to it by a loopback name
//!   (`localhost`, `127.0.0.1`, `[::1]`) or a name in `service.allowed_hosts`: a page in the
//!   user's browser cannot reach it through a DNS name of its own (DNS rebinding);
//!   A `Host` that is not plain ASCII, or holds anything but the characters of a host name
//!   or address, is refused too (it fails closed);
//! - a write (`POST`, `PUT`, `PATCH`, `DELETE`) from a browser page of another site is
//!   refused: an `Origin` that is `null` or neither this server's own (its scheme-less
//!   authority, as in `Host`) nor one of `service.cors_origins`, or a `Sec-Fetch-Site` of
//!   `cross-site`. Without a token, any page the operator opens could otherwise switch the
//!   served set or queue jobs; clients that are not browsers send neither header;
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

/// The host part of a `Host` header value (`name`, `1.2.3.4`, `::1`), lowercase; `None`
/// when it is not one: a name holds only letters, digits, `-` and `.`, an IPv6 address
/// (in brackets) only hex digits, `:` and `.`.
fn host_of(value: &str) -> Option<String> {
    let value = value.trim();
    let (host, name) = match value.strip_prefix('[') {
        Some(rest) => {
            let (inside, after) = rest.split_once(']')?;
            if !(after.is_empty() || after.strip_prefix(':').is_some_and(|p| p.parse::<u16>().is_ok())) {
                return None;
            }
            (inside, false)
        }
        None => {
            (value.rsplit_once(':').filter(|(_, port)| port.parse::<u16>().is_ok()).map_or(value, |(h, _)| h), true)
        }
    };
    let plain = if name {
        host.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'-' || c == b'.')
    } else {
        host.bytes().all(|c| c.is_ascii_hexdigit() || c == b':' || c == b'.')
    };
    (plain && !host.is_empty()).then(|| host.trim_end_matches('.').to_ascii_lowercase())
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
    let service = &state.config.service;
    if state.token.is_none() {
        // Fails closed: a Host that cannot be read as a host is no loopback name. (A request
        // without one, which no browser sends, is no rebinding attack.)
        if let Some(given) = request.headers().get(header::HOST)
            && let host = given.to_str().ok().and_then(host_of)
            && !host.as_deref().is_some_and(|h| host_allowed(h, &service.allowed_hosts))
        {
            let shown = match &host {
                Some(h) => format!("`{h}`"),
                None => {
                    let text = String::from_utf8_lossy(given.as_bytes()).escape_debug().to_string();
                    format!("the Host `{}`", text.chars().take(100).collect::<String>())
                }
            };
            let detail = format!(
                "this server has no token and answers only loopback names and service.allowed_hosts, not {shown}"
            );
            return ApiError::new(StatusCode::FORBIDDEN, ErrorCode::Forbidden, detail, None).into_response();
        }
    }
    if let Some(why) = cross_site_write(&request, &service.cors_origins) {
        let detail = format!("a write from another site's page is refused: {why}");
        return ApiError::new(StatusCode::FORBIDDEN, ErrorCode::Forbidden, detail, None).into_response();
    }
    next.run(request).await
}

/// Why a write looks sent by another site's page (`None`: it does not): its `Origin` is
/// `null`, or neither this server's (the authority in `Host`) nor an allowed origin; or its
/// `Sec-Fetch-Site` says `cross-site`.
fn cross_site_write(request: &Request, allowed: &[String]) -> Option<String> {
    use axum::http::Method;
    if matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS) {
        return None;
    }
    let headers = request.headers();
    let origin = headers.get(header::ORIGIN).map(|o| o.to_str());
    // A page of an allowed origin (CORS) may write, though its site is another.
    if let Some(Ok(o)) = origin
        && allowed.iter().any(|a| a.eq_ignore_ascii_case(o))
    {
        return None;
    }
    if headers.get("sec-fetch-site").is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"cross-site")) {
        return Some("Sec-Fetch-Site is cross-site".into());
    }
    let Ok(origin) = origin? else { return Some("the Origin is not plain text".into()) };
    if origin.eq_ignore_ascii_case("null") {
        return Some("the Origin is null (a sandboxed or local page)".into());
    }
    // This server's own pages (the dashboard): the Origin's authority is the Host.
    let authority = url::Url::parse(origin).ok().and_then(|u| {
        let host = u.host_str()?.to_ascii_lowercase();
        Some(match u.port() {
            Some(p) => format!("{host}:{p}"),
            None => host,
        })
    });
    let host = headers.get(header::HOST).and_then(|v| v.to_str().ok()).map(|h| h.trim().to_ascii_lowercase());
    match (authority, host) {
        (Some(a), Some(h)) if a == h || format!("[{}]", a.trim_matches(['[', ']'])) == h => None,
        _ => Some(format!(
            "its Origin `{}` is not this server's, nor one of service.cors_origins",
            origin.chars().take(100).collect::<String>()
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_from_other_sites_pages_are_told_apart() {
        let write = |origin: Option<&str>, fetch_site: Option<&str>, host: &str| {
            let mut b = axum::http::Request::builder().method("POST").uri("/v1/artifacts/reload").header("host", host);
            if let Some(o) = origin {
                b = b.header("origin", o);
            }
            if let Some(f) = fetch_site {
                b = b.header("sec-fetch-site", f);
            }
            cross_site_write(&b.body(axum::body::Body::empty()).unwrap(), &["https://dash.example.org".to_owned()])
        };
        assert_eq!(write(None, None, "localhost:8080"), None, "curl sends neither");
        assert_eq!(write(Some("http://localhost:8080"), Some("same-origin"), "localhost:8080"), None, "the dashboard");
        assert_eq!(write(Some("http://[::1]:8080"), None, "[::1]:8080"), None);
        assert_eq!(
            write(Some("https://dash.example.org"), Some("cross-site"), "localhost:8080"),
            None,
            "allowed (CORS)"
        );
        assert!(write(Some("https://dash.example.org.evil"), Some("cross-site"), "localhost:8080").is_some());
        for (origin, site) in [(Some("http://evil.example"), None), (Some("null"), None), (None, Some("cross-site"))] {
            assert!(write(origin, site, "localhost:8080").is_some(), "{origin:?} {site:?}");
        }
        // Another port of the same host is another origin.
        assert!(write(Some("http://localhost:9999"), Some("same-site"), "localhost:8080").is_some());
    }

    #[test]
    fn hosts_are_read_with_or_without_a_port() {
        assert_eq!(host_of("localhost:8080").as_deref(), Some("localhost"));
        assert_eq!(host_of("127.0.0.1").as_deref(), Some("127.0.0.1"));
        assert_eq!(host_of("[::1]:8080").as_deref(), Some("::1"));
        assert_eq!(host_of("Evil.Example.:80").as_deref(), Some("evil.example"));
        // What is not a host fails closed, however it ends.
        for bad in ["evil.example#.localhost", "evil.example/.localhost", "a b.localhost", "[::1]x", "", "[zz::1]"] {
            assert_eq!(host_of(bad), None, "{bad}");
        }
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
