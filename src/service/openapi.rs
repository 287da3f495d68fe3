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
    add(
        "503",
        "Timed out (`service.request_timeout`), or something the server needs is unavailable: a part of the \
         artifact set that is still being computed (with `Retry-After`; the detail names the part and the jobs that \
         make it)",
    );
    for (status, description) in [
        ("429", "Seconds to wait before retrying"),
        ("503", "Seconds to wait before retrying, when a part of the artifact set is being computed"),
    ] {
        if let Some(r) = responses.get_mut(status) {
            r["headers"] = json!({ "Retry-After": {
                "description": description,
                "schema": { "type": "integer", "minimum": 0 }
            }});
        }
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
    /// The most cyclists of a scene (`service.max_scene_cyclists`).
    pub scene_cyclists: usize,
    /// The most scenes of a batch (`service.max_batch / service.max_scene_cyclists`).
    pub batch_scenes: usize,
}

impl Limits {
    /// The limits of `config`.
    pub fn of(config: &Config) -> Self {
        let r = &config.reachability;
        let (max_speed, dy) = match r.game {
            GameName::Speed4d => (Some(config.dynamics.vehicle.max_speed), r.speed.grid.dy),
            GameName::Paper3d => (None, r.paper.grid.dy),
        };
        Self {
            horizon: crate::app::value_horizon(config),
            max_speed,
            dy: [dy.min, dy.max],
            scene_cyclists: config.service.max_scene_cyclists,
            batch_scenes: super::api::scenes::max_batch_scenes(config),
        }
    }
}

/// The document of a server running with `config`: [`document`] with [`Limits::of`] it
/// laid over (`openapi/openapi.json` is the default configuration's).
pub fn for_config(config: &Config) -> Value {
    let mut doc = document();
    tailor(&mut doc, &Limits::of(config));
    doc["components"]["schemas"]["Settings"] = settings_schema(config);
    doc
}

/// The schema of a job's configuration overrides: every key of the model's sections
/// (`app::jobs::JOB_SECTIONS`) that `--set` takes, typed as its default is, with the rule
/// its check enforces (`Config::settable`); no other key.
pub fn settings_schema(config: &Config) -> Value {
    let properties: serde_json::Map<String, Value> = config
        .settable(&crate::app::jobs::JOB_SECTIONS)
        .into_iter()
        .map(|(key, default, rule)| {
            let mut schema = match rule {
                Some(rule) => rule_schema(&rule),
                None => typed_like(&default),
            };
            // Not as `default`: generated clients would send every key's default, overriding
            // the configuration the jobs would otherwise run with.
            let current = format!("This server's value: `{default}`.");
            schema["description"] = json!(match schema["description"].as_str() {
                Some(d) => format!("{d}. {current}"),
                None => current,
            });
            (key, schema)
        })
        .collect();
    json!({
        "type": "object",
        "description": "Configuration keys and values, as `--set KEY=VALUE` takes them: the keys of the model's \
            sections, each typed and ranged as the server checks it. Rules across keys are checked on \
            submission and refused with 422 naming the key: an interval's `lo <= hi`, \
            `dqn.replay_capacity >= dqn.batch_size`, the speed grid's `v` and `vc` axes from 0 to \
            `dynamics.vehicle.max_speed` and `dynamics.cyclist_max_speed`, slices and checkpoints that are \
            multiples of `reachability.tube_step`, at most 200,000,000 grid nodes, `comfort.map = \"boxes\"` \
            with at least one box, a braking and a speeding-up vehicle acceleration.",
        "properties": properties,
        "additionalProperties": false,
        "example": { "dynamics.cyclist_startled.lateral_velocity": [-2.0, 2.0] }
    })
}

/// The JSON Schema of a setting's rule.
fn rule_schema(rule: &crate::settings::Rule) -> Value {
    use crate::settings::Rule;
    match rule {
        Rule::Number(range) => ranged(json!({ "type": "number" }), range),
        Rule::Count(range) => {
            let mut schema = ranged(json!({ "type": "integer", "minimum": 0, "maximum": i64::MAX }), range);
            // Whole ends as whole numbers (`64`, not `64.0`).
            for end in ["minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"] {
                if let Some(at) = schema[end].as_f64().filter(|at| at.fract() == 0.0 && at.abs() < 9e15) {
                    #[allow(clippy::cast_possible_truncation)] // whole and within i64, checked above
                    let whole = at as i64;
                    schema[end] = json!(whole);
                }
            }
            schema
        }
        Rule::Choice(names) => json!({ "type": "string", "enum": names }),
        Rule::List { item, min, max, unique } => {
            let mut schema = json!({ "type": "array", "items": rule_schema(item), "minItems": min });
            if let Some(max) = max {
                schema["maxItems"] = json!(max);
            }
            if *unique {
                schema["uniqueItems"] = json!(true);
            }
            schema
        }
        Rule::Interval => interval_schema(),
        Rule::Regions(axes) => json!({ "type": "array", "items": {
            "type": "object",
            "properties": axes.iter().map(|a| (a.to_string(), interval_schema())).collect::<serde_json::Map<_, _>>(),
            "additionalProperties": false,
        } }),
    }
}

fn interval_schema() -> Value {
    json!({ "type": "array", "items": { "type": "number" }, "minItems": 2, "maxItems": 2, "description": "[lo, hi] with lo <= hi" })
}

/// `schema` (a number's or an integer's) within `range`'s ends.
fn ranged(mut schema: Value, range: &crate::settings::Range) -> Value {
    if let Some(lo) = range.lo {
        let bound = if lo.inclusive { "minimum" } else { "exclusiveMinimum" };
        schema.as_object_mut().map(|o| o.remove("minimum"));
        schema[bound] = json!(lo.at);
    }
    if let Some(hi) = range.hi {
        let bound = if hi.inclusive { "maximum" } else { "exclusiveMaximum" };
        schema.as_object_mut().map(|o| o.remove("maximum"));
        schema[bound] = json!(hi.at);
    }
    schema
}

/// The schema of a setting no rule covers: its default's type (a whole number is an
/// unsigned count, as every such setting is).
fn typed_like(default: &Value) -> Value {
    match default {
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(_) => json!({ "type": "integer", "minimum": 0, "maximum": i64::MAX }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Array(items) => json!({ "type": "array", "items": items.first().map_or(json!({}), typed_like) }),
        _ => json!({}),
    }
}

/// Lays `limits` over a document made by [`document`]: a value request's `horizon` at most
/// the served horizon, for the game with speed a state's `speed` required within the
/// vehicle's speeds, and the pictures' `dy` and `speed` within the served grid, as the server
/// checks them (so that every schema-valid request of those operations is answered).
pub fn tailor(doc: &mut Value, limits: &Limits) {
    let schemas = &mut doc["components"]["schemas"];
    for request in ["SceneRecommendRequest", "SceneValueRequest", "BatchScene"] {
        schemas[request]["properties"]["cyclists"]["maxItems"] = json!(limits.scene_cyclists);
    }
    schemas["SceneBatchRequest"]["properties"]["scenes"]["maxItems"] = json!(limits.batch_scenes);
    for request in ["ValueRequest", "BatchValueRequest", "SceneValueRequest", "SceneBatchRequest"] {
        schemas[request]["properties"]["horizon"]["maximum"] = json!(limits.horizon);
    }
    if let Some(top) = limits.max_speed {
        for request in ["SceneValueRequest", "BatchScene"] {
            let scene = &mut schemas[request];
            scene["properties"]["speed"] = json!({ "type": "number", "minimum": 0.0, "maximum": top,
                "description": "The vehicle's speed [m/s] (required by the game with speed)." });
            if let Some(required) = scene["required"].as_array_mut() {
                required.push(json!("speed"));
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Values just past an end of `schema`'s range (a number's or an integer's).
    fn past_the_ends(schema: &Value) -> Vec<Value> {
        let integer = schema["type"] == "integer";
        let step = |at: f64| if integer { 1.0 } else { 1e-6 * at.abs().max(1.0) };
        let mut out = Vec::new();
        for (end, inclusive, below) in [
            ("minimum", true, true),
            ("exclusiveMinimum", false, true),
            ("maximum", true, false),
            ("exclusiveMaximum", false, false),
        ] {
            let Some(at) = schema[end].as_f64() else { continue };
            let past = match (inclusive, below) {
                (true, true) => at - step(at),
                (true, false) => at + step(at),
                (false, _) => at,
            };
            // i64::MAX + 1 cannot be written in TOML: the type, not the range, refuses it.
            if integer && past.abs() < 9e15 {
                #[allow(clippy::cast_possible_truncation)] // whole and small, checked above
                out.push(json!(past as i64));
            } else if !integer {
                out.push(json!(past));
            }
        }
        out
    }

    #[test]
    fn what_the_settings_schema_refuses_the_configuration_refuses_naming_the_key() {
        let config = Config::defaults();
        let schema = settings_schema(&config);
        let properties = schema["properties"].as_object().unwrap();
        // Every key of the model's sections is there, typed.
        assert!(properties.len() > 100, "{}", properties.len());
        assert_eq!(properties["dqn.gamma"]["exclusiveMaximum"], 1.0);
        assert_eq!(properties["navigation.accel_levels"]["maximum"], 21);
        assert_eq!(properties["reachability.game"]["enum"], json!(["speed-4d", "paper-3d"]));
        let mut checked = 0;
        for (key, property) in properties {
            let literal = |v: &Value| format!("{key}={v}");
            let mut refused = past_the_ends(property);
            if property["enum"].is_array() {
                refused.push(json!("no-such-name"));
            }
            if let Some(item) = property["items"]["maximum"].as_f64() {
                refused.push(json!([item + 1.0]));
            }
            if property["minItems"] == 1 {
                refused.push(json!([]));
            }
            for value in refused {
                let err = config.with_overrides(&[&literal(&value)]).expect_err(&literal(&value));
                assert!(err.to_string().contains(key.as_str()), "{}: {err}", literal(&value));
                checked += 1;
            }
        }
        assert!(checked > 80, "{checked} refusals checked");
    }
}
