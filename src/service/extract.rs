//! Request bodies: JSON objects only. serde reads a struct from a JSON array as readily as
//! from an object (`["evaluate"]` is a job spec in its sequence form), so a body whose JSON
//! is not an object is refused (422) before it is read as the request's type; a body that is
//! not JSON at all is malformed (400). Everything else is axum's `Json` (content type, size
//! limit, serde's message naming the field).

use axum::Json;
use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{StatusCode, header};
use serde::de::{DeserializeOwned, IgnoredAny};

use super::error::{ApiError, ErrorCode};

/// A JSON object body read as `T`.
#[derive(Clone, Copy, Debug)]
pub struct JsonObject<T>(pub T);

/// What kind of JSON value `bytes` holds, by its first significant byte.
fn kind_of(bytes: &[u8]) -> &'static str {
    match bytes.iter().find(|b| !b.is_ascii_whitespace()) {
        Some(b'{') => "an object",
        Some(b'[') => "an array",
        Some(b'"') => "a string",
        Some(b't' | b'f') => "a boolean",
        Some(b'n') => "null",
        Some(_) => "a number",
        None => "nothing",
    }
}

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for JsonObject<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<mime_like::Essence>().ok())
            .is_some_and(|m| m.is_json());
        if !json {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                ErrorCode::UnsupportedMediaType,
                "the body must be JSON: send `Content-Type: application/json`",
                None,
            ));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|e| {
            let status = e.status();
            let code = if status == StatusCode::PAYLOAD_TOO_LARGE {
                ErrorCode::PayloadTooLarge
            } else {
                ErrorCode::MalformedJson
            };
            ApiError::new(status, code, e.body_text(), None)
        })?;
        let kind = kind_of(&bytes);
        if kind != "an object" {
            // Valid JSON of the wrong shape is the request's shape being wrong; anything else
            // is not JSON.
            if serde_json::from_slice::<IgnoredAny>(&bytes).is_ok() {
                return Err(ApiError::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    ErrorCode::InvalidBody,
                    format!("the body must be a JSON object, got {kind}"),
                    None,
                ));
            }
        }
        let Json(value) = Json::<T>::from_bytes(&bytes)?;
        Ok(Self(value))
    }
}

/// The media type's essence (`type/subtype`, lowercase, parameters dropped), enough to tell
/// JSON (`application/json`, `application/*+json`) from anything else.
mod mime_like {
    /// `type/subtype`.
    pub struct Essence(String);

    impl std::str::FromStr for Essence {
        type Err = ();

        fn from_str(s: &str) -> Result<Self, ()> {
            let essence = s.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
            if essence.split('/').count() == 2 { Ok(Self(essence)) } else { Err(()) }
        }
    }

    impl Essence {
        pub fn is_json(&self) -> bool {
            self.0 == "application/json" || (self.0.starts_with("application/") && self.0.ends_with("+json"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_significant_byte_names_the_kind() {
        assert_eq!(kind_of(b"  {\"kind\": 1}"), "an object");
        assert_eq!(kind_of(b"[\"evaluate\"]"), "an array");
        assert_eq!(kind_of(b"\n 12"), "a number");
        assert_eq!(kind_of(b""), "nothing");
        let json = |s: &str| s.parse::<mime_like::Essence>().is_ok_and(|m| m.is_json());
        assert!(
            json("application/json; charset=utf-8") && json("Application/JSON") && json("application/problem+json")
        );
        assert!(!json("text/plain") && !json("application/jsonx") && !json("json"));
    }
}
