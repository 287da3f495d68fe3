//! The OpenAPI 3.1 document: generated from the handlers' annotations, then completed in one
//! place with what every operation shares, so that the document says exactly what the server
//! answers: the error responses (all `application/problem+json`), `Retry-After` on 429, the
//! picture media types and the optional bearer token of the writes.

use serde_json::{Value, json};
use utoipa::OpenApi;

use super::api;
use super::error::{ErrorBody, ErrorCode, PROBLEM_JSON};
use crate::config::Config;
use crate::reach::GameName;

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

/// The document every configuration shares (the operations and their types), before
/// [`tailor`] lays a configuration's limits over it.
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
    // The job kinds are a tagged union the server reads strictly, composed by the registry
    // (`app::jobs::kinds`) of each kind's own schema, which each kind refines.
    crate::app::jobs::kinds::refine_document(&mut doc);
    // Given, an evaluation's `policies` name at least one (the server refuses an empty map).
    doc["components"]["schemas"]["PolicyFiles"]["minProperties"] = json!(1);
    doc["components"]["securitySchemes"] = json!({ "bearer": {
        "type": "http",
        "scheme": "bearer",
        "description": "Writes (submitting and canceling jobs, switching the artifact set) need `Authorization: Bearer <token>` when the server runs with CYCLESAFE_TOKEN; reads never do."
    }});
    doc
}

/// What a server takes beyond what every operation's types say: the limits of the
/// configuration it runs with, which its document (`GET /openapi.json`, and `cyclesafe
/// openapi`) states.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// The longest horizon a value request may ask for [s] (`configured::value_horizon`).
    pub horizon: f64,
    /// The vehicle's top speed [m/s] when the game needs the speed (the game with speed);
    /// `None` for the paper's game, which ignores it.
    pub max_speed: Option<f64>,
    /// The grid's `dy` axis [m], which the pictures slice within.
    pub dy: [f64; 2],
}

impl Limits {
    /// The limits of `config`.
    pub fn of(config: &Config) -> Self {
        let r = &config.reachability;
        let (max_speed, dy) = match r.game {
            GameName::Speed4d => (Some(config.dynamics.vehicle.max_speed), r.speed.grid.dy),
            GameName::Paper3d => (None, r.paper.grid.dy),
        };
        Self { horizon: crate::app::value_horizon(config), max_speed, dy: [dy.min, dy.max] }
    }
}

/// The document of a server running with `config`: [`document`] with [`Limits::of`] it
/// laid over (`openapi/openapi.json` is the default configuration's).
pub fn for_config(config: &Config) -> Value {
    let mut doc = document();
    tailor(&mut doc, &Limits::of(config));
    doc
}

/// Lays `limits` over a document made by [`document`]: a value request's `horizon` at most
/// the served horizon, for the game with speed a state's `speed` required within the
/// vehicle's speeds, and the pictures' `dy` and `speed` within the served grid, as the server
/// checks them (so that every schema-valid request of those operations is answered).
pub fn tailor(doc: &mut Value, limits: &Limits) {
    let schemas = &mut doc["components"]["schemas"];
    for request in ["ValueRequest", "BatchValueRequest"] {
        schemas[request]["properties"]["horizon"]["maximum"] = json!(limits.horizon);
    }
    if let Some(top) = limits.max_speed {
        let state = &mut schemas["RelativeState"];
        state["properties"]["speed"]["type"] = json!("number");
        state["properties"]["speed"]["maximum"] = json!(top);
        if let Some(required) = state["required"].as_array_mut() {
            required.push(json!("speed"));
        }
    }
    let get = &mut doc["paths"]["/v1/safety/value"]["get"]["parameters"];
    for p in get.as_array_mut().into_iter().flatten() {
        match p["name"].as_str() {
            Some("horizon") => p["schema"]["maximum"] = json!(limits.horizon),
            Some("speed") => {
                if let Some(top) = limits.max_speed {
                    p["required"] = json!(true);
                    p["schema"]["maximum"] = json!(top);
                }
            }
            _ => {}
        }
    }
    for picture in ["/v1/pictures/value-slice", "/v1/pictures/time-to-unsafe"] {
        let params = &mut doc["paths"][picture]["get"]["parameters"];
        for p in params.as_array_mut().into_iter().flatten() {
            match p["name"].as_str() {
                Some("dy") => {
                    (p["schema"]["minimum"], p["schema"]["maximum"]) = (json!(limits.dy[0]), json!(limits.dy[1]))
                }
                Some("speed") => {
                    if let Some(top) = limits.max_speed {
                        p["schema"]["maximum"] = json!(top);
                    }
                }
                _ => {}
            }
        }
    }
    let info = &mut doc["info"]["description"];
    let speed = match limits.max_speed {
        Some(top) => format!("; a state's `speed` is required, in [0, {top}] m/s"),
        None => String::new(),
    };
    *info = json!(format!(
        "{} The limits of the server's configuration: value horizons up to {} s{speed}.",
        info.as_str().unwrap_or(""),
        limits.horizon
    ));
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

/// The document of `config` as a typed value, for the interactive docs.
pub fn typed(config: &Config) -> utoipa::openapi::OpenApi {
    serde_json::from_value(for_config(config)).expect("the completed document is an OpenAPI document")
}
