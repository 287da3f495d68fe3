//! The one error body of the API, and the single place that maps errors to status codes.
//!
//! Every 4xx and 5xx answer is an RFC 9457 problem (`application/problem+json`): `type`
//! (always `about:blank`: the status says it), `title` (the status's reason phrase),
//! `status`, `detail` (what is wrong, for people), and two extension members, `code` (a
//! machine-readable kind) and `field` (the offending field, when there is one).

use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The media type of every error answer.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// Seconds a client is told to wait after a 429 (`Retry-After`).
pub const RETRY_AFTER_S: u64 = 1;

/// Every 4xx and 5xx answer has this body (RFC 9457, with `code` and `field`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"type": "about:blank", "title": "Unprocessable Entity", "status": 422, "detail": "states: at most 10000 items per request, got 10001", "code": "invalid_field", "field": "states"}))]
pub struct ErrorBody {
    /// The problem type: `about:blank` (the status code says what kind of problem it is).
    #[serde(rename = "type")]
    pub kind: String,
    /// The status code's reason phrase.
    pub title: String,
    /// The HTTP status code.
    #[schema(minimum = 400, maximum = 599)]
    pub status: u16,
    /// What is wrong, for people.
    pub detail: String,
    /// Machine-readable kind.
    #[schema(value_type = ErrorCode)]
    pub code: String,
    /// The offending field, when there is one (`states[3].dx`, `limit`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// The machine-readable kinds of error.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The body is not JSON (400).
    MalformedJson,
    /// The body is JSON of the wrong shape: a wrong type, a missing or unknown field (422).
    InvalidBody,
    /// A field with a bad value (422).
    InvalidField,
    /// Bad query parameters (400).
    InvalidQuery,
    /// Bad path parameters (400).
    InvalidPath,
    /// The body is not `application/json` (415).
    UnsupportedMediaType,
    /// The body is larger than `service.max_body_bytes` (413).
    PayloadTooLarge,
    /// No such resource (404).
    NotFound,
    /// The method is not allowed on this path (405).
    MethodNotAllowed,
    /// The resource is in a state that does not allow it (409).
    Conflict,
    /// A bearer token is needed (401).
    Unauthorized,
    /// The request is not one this server answers: a foreign `Host` without a token (403).
    Forbidden,
    /// Too much work queued; retry after `Retry-After` seconds (429).
    Overloaded,
    /// The server lacks something right now (503).
    Unavailable,
    /// The request took longer than `service.request_timeout` (503).
    Timeout,
    /// A failure of the server (500).
    Internal,
}

impl ErrorCode {
    /// The name in bodies.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::MalformedJson => "malformed_json",
            Self::InvalidBody => "invalid_body",
            Self::InvalidField => "invalid_field",
            Self::InvalidQuery => "invalid_query",
            Self::InvalidPath => "invalid_path",
            Self::UnsupportedMediaType => "unsupported_media_type",
            Self::PayloadTooLarge => "payload_too_large",
            Self::NotFound => "not_found",
            Self::MethodNotAllowed => "method_not_allowed",
            Self::Conflict => "conflict",
            Self::Unauthorized => "unauthorized",
            Self::Forbidden => "forbidden",
            Self::Overloaded => "overloaded",
            Self::Unavailable => "unavailable",
            Self::Timeout => "timeout",
            Self::Internal => "internal",
        }
    }
}

/// An error answered to a client.
#[derive(Clone, Debug, PartialEq)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// The body (boxed: errors travel in every handler's `Result`).
    pub body: Box<ErrorBody>,
    /// `Retry-After` [s], when the client is told when to come back (a 429 always is).
    pub retry_after: Option<u64>,
}

impl ApiError {
    /// An error of `status` and `code`.
    pub fn new(status: StatusCode, code: ErrorCode, detail: impl Into<String>, field: Option<&str>) -> Self {
        Self {
            status,
            body: Box::new(ErrorBody {
                kind: "about:blank".into(),
                title: status.canonical_reason().unwrap_or("Error").into(),
                status: status.as_u16(),
                detail: detail.into(),
                code: code.as_str().into(),
                field: field.map(String::from),
            }),
            retry_after: (status == StatusCode::TOO_MANY_REQUESTS).then_some(RETRY_AFTER_S),
        }
    }

    /// The same error with `Retry-After: seconds`.
    #[must_use]
    pub fn retry_after(mut self, seconds: u64) -> Self {
        self.retry_after = Some(seconds);
        self
    }

    /// A request field with a bad value (422).
    pub fn invalid(field: &str, message: impl Into<String>) -> Self {
        let detail = format!("{field}: {}", message.into());
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, ErrorCode::InvalidField, detail, Some(field))
    }

    /// An unknown resource (404).
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, ErrorCode::NotFound, message, None)
    }

    /// The resource's state does not allow it (409).
    pub fn conflict(message: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, ErrorCode::Conflict, message, None)
    }

    /// Something the server lacks right now (503).
    pub fn unavailable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, ErrorCode::Unavailable, message, None)
    }

    /// Too much work queued (429, with `Retry-After`).
    pub fn overloaded() -> Self {
        Self::new(StatusCode::TOO_MANY_REQUESTS, ErrorCode::Overloaded, "too many requests queued; retry shortly", None)
    }

    /// A bearer token is needed (401, with `WWW-Authenticate: Bearer`).
    pub fn unauthorized() -> Self {
        Self::new(
            StatusCode::UNAUTHORIZED,
            ErrorCode::Unauthorized,
            "this endpoint needs `Authorization: Bearer <token>` (the server's CYCLESAFE_TOKEN)",
            None,
        )
    }

    /// The method is not allowed on this path (405).
    pub fn method_not_allowed() -> Self {
        Self::new(
            StatusCode::METHOD_NOT_ALLOWED,
            ErrorCode::MethodNotAllowed,
            "this method is not allowed here; see /docs",
            None,
        )
    }

    /// A failure of the server (500); the details go to the log, not to the client.
    pub fn internal(context: &str, error: impl std::fmt::Display) -> Self {
        tracing::error!("{context}: {error}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            ErrorCode::Internal,
            format!("{context} failed; see the server log"),
            None,
        )
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::to_vec(&self.body).unwrap_or_default();
        let mut response = (self.status, body).into_response();
        let headers = response.headers_mut();
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if let Some(seconds) = self.retry_after {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        if self.status == StatusCode::UNAUTHORIZED {
            headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}

/// A store failure is the server's (500); the cause goes to the log, not to the client.
impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        Self::internal("reading or writing the store", e)
    }
}

/// A job the admission refused: the status of its kind, its words, its field.
impl From<crate::app::jobs::admission::Refusal> for ApiError {
    fn from(r: crate::app::jobs::admission::Refusal) -> Self {
        use crate::app::jobs::admission::Refusal;
        let (status, code) = match r {
            Refusal::Store(e) => return e.into(),
            Refusal::Invalid { .. } => (StatusCode::UNPROCESSABLE_ENTITY, ErrorCode::InvalidField),
            Refusal::NotFound { .. } => (StatusCode::NOT_FOUND, ErrorCode::NotFound),
            Refusal::Conflict { .. } => (StatusCode::CONFLICT, ErrorCode::Conflict),
            Refusal::QueueFull(_) | Refusal::Busy(_) => (StatusCode::TOO_MANY_REQUESTS, ErrorCode::Overloaded),
            Refusal::Internal(m) => return Self::internal("admitting a job", m),
        };
        Self::new(status, code, r.to_string(), r.field())
    }
}

/// A checked input out of its bounds is a 422 naming the field.
impl From<crate::app::inputs::InputError> for ApiError {
    fn from(e: crate::app::inputs::InputError) -> Self {
        Self::invalid(&e.field, e.message)
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        let status = r.status();
        let code = match r {
            JsonRejection::JsonSyntaxError(_) => ErrorCode::MalformedJson,
            JsonRejection::MissingJsonContentType(_) => ErrorCode::UnsupportedMediaType,
            _ if status == StatusCode::PAYLOAD_TOO_LARGE => ErrorCode::PayloadTooLarge,
            JsonRejection::JsonDataError(_) => ErrorCode::InvalidBody,
            _ => ErrorCode::MalformedJson,
        };
        // serde's message names the field path and the problem (e.g. "states[0].dx: invalid type").
        Self::new(status, code, r.body_text(), None)
    }
}

impl From<QueryRejection> for ApiError {
    fn from(r: QueryRejection) -> Self {
        Self::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidQuery, r.body_text(), None)
    }
}

impl From<PathRejection> for ApiError {
    fn from(r: PathRejection) -> Self {
        Self::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidPath, r.body_text(), None)
    }
}
