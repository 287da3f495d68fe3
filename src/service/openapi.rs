//! The OpenAPI 3.1 document: generated from the handlers' annotations, then completed in one
//! place with what every operation shares, so that the document says exactly what the server
//! answers: the error responses (all `application/problem+json`), `Retry-After` on 429, the
//! picture media types and the optional bearer token of the writes.

use serde_json::{Value, json};
use utoipa::OpenApi;

use super::api;
use super::error::{ErrorBody, ErrorCode, PROBLEM_JSON};

/// The document's frame; the paths come from the endpoints' list (`service::endpoints`).
#[derive(OpenApi)]
#[openapi(
    info(title = "cyclesafe", description = "Safety values, comfort classification, action recommendations, evaluations and cyclist events for automated vehicles passing and following cyclists. Every error is an RFC 9457 problem (`application/problem+json`) with the extension members `code` and `field`."),
    components(schemas(ErrorBody, ErrorCode, api::pictures::PictureFormat, crate::store::splits::Split)),
    tags(
        (name = "safety", description = "HJ safety values"),
        (name = "comfort", description = "Cyclist comfort"),
        (name = "actions", description = "Navigation policies (DQN) and the HJ safety filter"),
        (name = "events", description = "Cyclist events"),
        (name = "artifacts", description = "Loaded artifacts and the published artifact sets"),
        (name = "evaluations", description = "Stored evaluation runs (Table I)"),
        (name = "pictures", description = "Figures"),
        (name = "jobs", description = "Background jobs (persisted)"),
        (name = "operations", description = "Health and metrics"),
    )
)]
struct Annotated;

/// Operations that change state: they need the bearer token when the server has one.
const WRITES: [(&str, &str); 3] =
    [("/v1/jobs", "post"), ("/v1/jobs/{id}/cancel", "post"), ("/v1/artifacts/reload", "post")];

/// Operations answering a picture.
const PICTURES: [&str; 2] = ["/v1/pictures/value-slice", "/v1/pictures/event/{id}"];

fn problem(description: &str) -> Value {
    json!({
        "description": description,
        "content": { PROBLEM_JSON: { "schema": { "$ref": "#/components/schemas/ErrorBody" } } }
    })
}

/// Completes one operation.
fn complete(path: &str, method: &str, op: &mut Value) {
    let has_body = op.get("requestBody").is_some();
    let params = op.get("parameters").and_then(Value::as_array).cloned().unwrap_or_default();
    let has_query = params.iter().any(|p| p["in"] == "query");
    let has_path = params.iter().any(|p| p["in"] == "path");
    let responses = op["responses"].as_object_mut().expect("every operation has responses");
    // Error bodies are problems, whatever the annotation said.
    for (_, r) in responses.iter_mut() {
        if let Some(content) = r.get_mut("content").and_then(Value::as_object_mut)
            && let Some(body) = content.remove("application/json")
        {
            if body["schema"]["$ref"] == "#/components/schemas/ErrorBody" {
                content.insert(PROBLEM_JSON.into(), body);
            } else {
                content.insert("application/json".into(), body);
            }
        }
    }
    let mut add = |status: &str, description: &str| {
        responses.entry(status).or_insert_with(|| problem(description));
    };
    if has_body {
        add("400", "The body is not JSON");
        add("413", "The body is larger than `service.max_body_bytes`");
        add("415", "The body is not `application/json`");
        add(
            "422",
            "The body has the wrong shape (a wrong type, a missing, unknown or repeated field) or a field a bad value",
        );
    }
    if has_query {
        add("400", "Bad query parameters: an unknown parameter, a wrong type or an unknown value");
    }
    if has_path {
        add("400", "A path parameter of the wrong type");
    }
    add("500", "A failure of the server (details in its log)");
    add("503", "Timed out (`service.request_timeout`) or something the server needs is unavailable");
    if let Some(r) = responses.get_mut("429") {
        r["headers"] = json!({ "Retry-After": {
            "description": "Seconds to wait before retrying",
            "schema": { "type": "integer", "minimum": 0 }
        }});
    }
    if PICTURES.contains(&path) {
        let picture = |media: &str| json!({ "schema": { "type": "string", "contentMediaType": media } });
        responses.get_mut("200").expect("a picture operation answers 200")["content"] =
            json!({ "image/png": picture("image/png"), "image/svg+xml": picture("image/svg+xml") });
    }
    if path == "/v1/value-functions/{name}" {
        let r = responses.get_mut("200").expect("the download answers 200");
        r["content"] = json!({ "application/octet-stream": {
            "schema": { "type": "string", "contentMediaType": "application/octet-stream" } } });
        r["headers"] = json!({
            "ETag": { "description": "The array's sha256", "schema": { "type": "string" } },
            "X-Grid": { "description": "The grid: `dx=min:max:nodes; dv=...; dy=...`", "schema": { "type": "string" } }
        });
    }
    if WRITES.contains(&(path, method)) {
        // Open when the server has no token, the bearer token when it has one.
        op["security"] = json!([{}, { "bearer": [] }]);
    }
}

/// The document the server serves and `openapi/openapi.json` holds.
pub fn document() -> Value {
    let (open, guarded) = super::endpoints();
    let paths = open.merge(guarded).into_openapi();
    let annotated = Annotated::openapi().merge_from(paths);
    let mut doc = serde_json::to_value(annotated).expect("the OpenAPI document serialises");
    for (path, item) in doc["paths"].as_object_mut().expect("paths").iter_mut() {
        for (method, op) in item.as_object_mut().expect("a path item").iter_mut() {
            if op.get("responses").is_some() {
                complete(path, method, op);
            }
        }
    }
    // A map of any values (a sweep configuration's settings) comes out as an empty schema,
    // which the typed document cannot read back: `true` says the same.
    any_values(&mut doc);
    // The job kinds are a tagged union the server reads strictly: no other field in either.
    if let Some(kinds) = doc["components"]["schemas"]["JobRequest"]["oneOf"].as_array_mut() {
        for kind in kinds {
            kind["additionalProperties"] = json!(false);
        }
    }
    doc["components"]["securitySchemes"] = json!({ "bearer": {
        "type": "http",
        "scheme": "bearer",
        "description": "Writes (submitting and canceling jobs, switching the artifact set) need `Authorization: Bearer <token>` when the server runs with CYCLESAFE_TOKEN; reads never do."
    }});
    doc
}

/// Replaces every `"additionalProperties": {}` with `true` (both allow any value).
fn any_values(v: &mut Value) {
    match v {
        Value::Object(o) => {
            if o.get("additionalProperties").is_some_and(|a| a.as_object().is_some_and(|m| m.is_empty())) {
                o.insert("additionalProperties".into(), Value::Bool(true));
            }
            o.values_mut().for_each(any_values);
        }
        Value::Array(a) => a.iter_mut().for_each(any_values),
        _ => {}
    }
}

/// The document as a typed value, for the interactive docs.
pub fn typed() -> utoipa::openapi::OpenApi {
    serde_json::from_value(document()).expect("the completed document is an OpenAPI document")
}
