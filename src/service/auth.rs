//! Optional bearer token on state-changing endpoints, compared in constant time. The token
//! comes from `CYCLESAFE_TOKEN` (never from a file that might be logged) and is never logged.

use axum::extract::{Request, State};
use axum::http::{Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;

/// The shortest token accepted [bytes].
pub const TOKEN_MIN_BYTES: usize = 16;

/// The token of `CYCLESAFE_TOKEN`: none when unset or empty; an error (naming the variable,
/// never the value) when it is shorter than [`TOKEN_MIN_BYTES`] or holds whitespace, which a
/// guessable or mistyped secret does.
pub fn token_from_env() -> anyhow::Result<Option<String>> {
    let Ok(token) = std::env::var("CYCLESAFE_TOKEN") else { return Ok(None) };
    check_token(&token)
}

fn check_token(token: &str) -> anyhow::Result<Option<String>> {
    if token.is_empty() {
        return Ok(None);
    }
    if token.chars().any(char::is_whitespace) {
        anyhow::bail!(
            "CYCLESAFE_TOKEN holds whitespace: use a random token, e.g. `head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \\n'`"
        );
    }
    if token.len() < TOKEN_MIN_BYTES {
        anyhow::bail!(
            "CYCLESAFE_TOKEN is {} bytes long, shorter than {TOKEN_MIN_BYTES}: use a random token, e.g. `head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \\n'`",
            token.len()
        );
    }
    Ok(Some(token.to_owned()))
}

/// Equality whose time depends on the lengths only.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = a.len() ^ b.len();
    for i in 0..a.len().max(b.len()) {
        diff |= usize::from(a.get(i).copied().unwrap_or(0) ^ b.get(i).copied().unwrap_or(0));
    }
    diff == 0
}

/// The token writes need, if any (shared, cheap to clone per request).
pub type Token = Option<std::sync::Arc<str>>;

/// Rejects writes (POST, PUT, PATCH, DELETE) without the configured bearer token.
pub async fn require_token(State(token): State<Token>, request: Request, next: Next) -> Response {
    let Some(token) = token.as_deref() else { return next.run(request).await };
    let writes = !matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if !writes {
        return next.run(request).await;
    }
    let given =
        request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(bearer_token).unwrap_or("");
    if constant_time_eq(given.as_bytes(), token.as_bytes()) {
        next.run(request).await
    } else {
        ApiError::unauthorized().into_response()
    }
}

/// The token of an `Authorization` value `Bearer <token>` (the scheme name in any case, as
/// RFC 9110 says scheme names are compared).
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.trim().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| token.trim_start())
}

#[cfg(test)]
mod tests {
    use super::{bearer_token, check_token, constant_time_eq};

    #[test]
    fn short_or_blank_tokens_are_refused_without_showing_them() {
        assert_eq!(check_token("").unwrap(), None, "empty: no token");
        for bad in ["xyzzy", "                    ", "qwertyuiop asdfghjkl", "0123456789abcde"] {
            let err = check_token(bad).unwrap_err().to_string();
            assert!(err.contains("CYCLESAFE_TOKEN"), "{err}");
            for word in bad.split_whitespace() {
                assert!(!err.contains(word), "the token is not shown: {err}");
            }
        }
        assert_eq!(check_token("0123456789abcdef").unwrap().as_deref(), Some("0123456789abcdef"));
    }

    #[test]
    fn scheme_names_are_case_insensitive() {
        for v in ["Bearer abc", "bearer abc", "BEARER  abc", " Bearer abc "] {
            assert_eq!(bearer_token(v), Some("abc"), "{v}");
        }
        assert_eq!(bearer_token("Basic abc"), None);
        assert_eq!(bearer_token("Bearer"), None);
    }

    #[test]
    fn compares_bytes() {
        assert!(constant_time_eq(b"secret", b"secret"));
        assert!(!constant_time_eq(b"secret", b"secreT"));
        assert!(!constant_time_eq(b"secret", b"secret2"));
        assert!(!constant_time_eq(b"", b"x"));
    }
}
