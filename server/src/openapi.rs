//! The OpenAPI document the server serves: what utoipa derives from the
//! handlers' annotations, completed here with what the annotations cannot
//! say well: the file schemas of `proto::schemas` (map, camera, detection
//! record) in place of "any object", the building ID pattern, the bearer
//! scheme, and the answers that the shared layers give on every route they
//! cover (authentication and rate limit, path and body extraction, the
//! body limit, the request timeout, the store), so each operation lists
//! every status it can answer.

use std::sync::OnceLock;

use serde_json::{Value, json};
use utoipa::OpenApi;

/// The document (built once).
pub fn document() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(build)
}

fn build() -> Value {
    let mut doc =
        serde_json::to_value(crate::routes::ApiDoc::openapi()).expect("utoipa's document is JSON");
    widen_unsigned(&mut doc);
    embed_file_schemas(&mut doc);
    use_file_schemas(&mut doc);
    add_security(&mut doc);
    add_shared_answers(&mut doc);
    add_links(&mut doc);
    doc
}

/// utoipa writes Rust's `u32` and `u64` as `int32` and `int64` with a
/// minimum of 0, which says the top half of their range is refused; the
/// server takes all of it. Their bounds, then, without the signed format.
fn widen_unsigned(v: &mut Value) {
    match v {
        Value::Object(m) => {
            let unsigned = m.get("minimum").and_then(Value::as_u64) == Some(0);
            let max = match m.get("format").and_then(Value::as_str) {
                Some("int32") if unsigned => Some(json!(u32::MAX)),
                Some("int64") if unsigned => Some(json!(u64::MAX)),
                _ => None,
            };
            if let Some(max) = max {
                m.remove("format");
                m.entry("maximum").or_insert(max);
            }
            m.values_mut().for_each(widen_unsigned);
        }
        Value::Array(a) => a.iter_mut().for_each(widen_unsigned),
        _ => {}
    }
}

/// `#/components/schemas/NAME`.
fn component(name: &str) -> Value {
    json!({ "$ref": format!("#/components/schemas/{name}") })
}

/// Puts each file schema, and its `$defs`, among the components (their
/// `#/$defs/…` references rewritten to match).
fn embed_file_schemas(doc: &mut Value) {
    let schemas = doc["components"]["schemas"]
        .as_object_mut()
        .expect("utoipa writes components.schemas");
    for (title, text) in retroloc_proto::schemas::ALL {
        let mut schema: Value = serde_json::from_str(text).expect("the file schemas are JSON");
        rewrite_defs_refs(&mut schema);
        let obj = schema.as_object_mut().expect("a file schema is an object");
        obj.remove("$schema");
        obj.remove("$id");
        if let Some(Value::Object(defs)) = obj.remove("$defs") {
            for (name, def) in defs {
                let clash = schemas.insert(name.clone(), def);
                assert!(clash.is_none(), "two schemas named {name}");
            }
        }
        let clash = schemas.insert(title.to_string(), schema);
        assert!(clash.is_none(), "two schemas named {title}");
    }
}

fn rewrite_defs_refs(v: &mut Value) {
    match v {
        Value::Object(m) => {
            if let Some(Value::String(r)) = m.get_mut("$ref")
                && let Some(name) = r.strip_prefix("#/$defs/")
            {
                *r = format!("#/components/schemas/{name}");
            }
            m.values_mut().for_each(rewrite_defs_refs);
        }
        Value::Array(a) => a.iter_mut().for_each(rewrite_defs_refs),
        _ => {}
    }
}

/// The request bodies and fields that carry a file: their schema.
fn use_file_schemas(doc: &mut Value) {
    let paths = &mut doc["paths"];
    for method in ["put", "post"] {
        paths["/v1/buildings/{building}/map"][method]["requestBody"]["content"] =
            json!({ "application/json": { "schema": component("MapFile") } });
    }
    paths["/v1/buildings/{building}/camera"]["put"]["requestBody"]["content"] = json!({
        "application/json": { "schema": { "oneOf": [component("CameraFile"), component("OpenCvCalibration")] } },
        "application/yaml": { "schema": {
            "type": "string",
            "description": "An OpenCV calibration file in its YAML form (FORMATS.md §3.2), at most 256 KiB."
        } }
    });
    let locate = &mut doc["components"]["schemas"]["LocateRequest"]["properties"];
    let description = locate["camera"]["description"].clone();
    locate["camera"] = json!({
        "oneOf": [component("CameraFile"), { "type": "null" }],
        "description": description,
    });
    locate["detections"]["items"] = component("DetectionRecord");
    // Every `building` parameter is a building identifier.
    for_each_operation(doc, |_, _, op| {
        let params = op.get_mut("parameters").and_then(Value::as_array_mut);
        for p in params.into_iter().flatten() {
            if p["name"] == "building" {
                p["schema"] = component("BuildingId");
            }
        }
    });
}

/// The bearer token on every `/v1` route (`?token=` where a browser cannot
/// set headers: WebSocket and SSE); none elsewhere.
fn add_security(doc: &mut Value) {
    doc["components"]["securitySchemes"] = json!({
        "bearer": { "type": "http", "scheme": "bearer",
            "description": "The admin token, or a building token (role submit or read)." },
        "query_token": { "type": "apiKey", "in": "query", "name": "token",
            "description": "The same token as a query parameter (WebSocket and SSE routes, for browsers)." }
    });
    for_each_operation(doc, |path, _, op| {
        let streams = op["tags"]
            .as_array()
            .is_some_and(|t| t.iter().any(|t| t == "websocket"));
        op["security"] = if !path.starts_with("/v1/") {
            json!([])
        } else if streams {
            json!([{ "bearer": [] }, { "query_token": [] }])
        } else {
            json!([{ "bearer": [] }])
        };
    });
}

/// The answers of the layers every route of a kind passes through.
fn add_shared_answers(doc: &mut Value) {
    for_each_operation(doc, |path, _, op| {
        let params: Vec<(String, String, String)> = op["parameters"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|p| {
                let kind = p["schema"]["type"].as_str().unwrap_or("string").to_string();
                (
                    p["in"].as_str().unwrap_or_default().to_string(),
                    p["name"].as_str().unwrap_or_default().to_string(),
                    kind,
                )
            })
            .collect();
        let has_body = op.get("requestBody").is_some();
        let responses = op["responses"]
            .as_object_mut()
            .expect("every operation has responses");
        let mut add = |status: &str, description: &str| {
            responses
                .entry(status)
                .or_insert_with(|| error_answer(description));
        };
        add(
            "408",
            "the request took longer than the server's --request-timeout-ms",
        );
        if !path.starts_with("/v1/") {
            return;
        }
        add(
            "401",
            "no token, or one the server does not know or has revoked",
        );
        if path != "/v1/me" {
            add(
                "403",
                "the token may not do this: another building's, or a role without the right",
            );
        }
        add(
            "429",
            "the token is over its requests per second or its connections; retry after Retry-After seconds",
        );
        add(
            "500",
            "a fault of the server (logged; the message says no more)",
        );
        add("503", "the store (PostgreSQL) did not answer");
        if params.iter().any(|(_, name, _)| name == "building") {
            add("404", "no such building (or no such resource in it)");
        }
        let typed_path = params
            .iter()
            .any(|(place, _, kind)| place == "path" && kind != "string");
        let has_query = params.iter().any(|(place, _, _)| place == "query");
        if typed_path || has_query {
            add(
                "400",
                "a path segment or query parameter that is not of its type or range",
            );
        }
        if has_body {
            add(
                "400",
                "a body that is not the route's format; the message names the place",
            );
            add("413", "a body over the server's --max-body-bytes");
        }
        if let Some(Value::Object(too_many)) = responses.get_mut("429") {
            too_many.insert(
                "headers".into(),
                json!({ "Retry-After": { "description": "Seconds to wait", "schema": { "type": "integer", "minimum": 0 } } }),
            );
        }
    });
}

/// OpenAPI links from the routes that create something to the routes that
/// use it (the building a creation answers, a token's or webhook's ID, a
/// pushed map's version), for client generators and for schemathesis's
/// stateful phase. A building's map, camera and plans exist only once
/// pushed, so only the routes that answer for a bare building are linked
/// from its creation.
fn add_links(doc: &mut Value) {
    let building = json!({ "building": "$response.body#/id" });
    let same_building = || json!({ "building": "$request.path.building" });
    let with_id = || json!({ "building": "$request.path.building", "id": "$response.body#/id" });
    let links = [
        (
            "/v1/buildings",
            "post",
            "201",
            [
                "get_building",
                "delete_building",
                "push",
                "put_camera",
                "create_token",
                "list_tokens",
                "create_webhook",
                "list_webhooks",
                "list_recordings",
                "versions",
                "list_plans",
                "all",
            ]
            .map(|op| (op, building.clone()))
            .to_vec(),
        ),
        (
            "/v1/buildings/{building}/tokens",
            "post",
            "201",
            vec![("delete_token", with_id())],
        ),
        (
            "/v1/buildings/{building}/webhooks",
            "post",
            "201",
            vec![("delete_webhook", with_id()), ("deliveries", with_id())],
        ),
        (
            "/v1/buildings/{building}/map",
            "put",
            "201",
            vec![
                ("latest", same_building()),
                ("warnings", same_building()),
                (
                    "version",
                    json!({ "building": "$request.path.building", "version": "$response.body#/version" }),
                ),
            ],
        ),
    ];
    for (path, method, status, targets) in links {
        let answer = &mut doc["paths"][path][method]["responses"][status];
        assert!(answer.is_object(), "{method} {path} answers {status}");
        let mut map = serde_json::Map::new();
        for (op, parameters) in targets {
            map.insert(
                op.to_string(),
                json!({ "operationId": op, "parameters": parameters }),
            );
        }
        answer["links"] = Value::Object(map);
    }
}

/// An answer with the error body.
fn error_answer(description: &str) -> Value {
    json!({
        "description": description,
        "content": { "application/json": { "schema": component("ErrorBody") } }
    })
}

/// Calls `f(path, method, operation)` for every operation of the document.
fn for_each_operation(doc: &mut Value, mut f: impl FnMut(&str, &str, &mut Value)) {
    let Some(paths) = doc["paths"].as_object_mut() else {
        return;
    };
    for (path, item) in paths.iter_mut() {
        let Some(item) = item.as_object_mut() else {
            continue;
        };
        for (method, op) in item.iter_mut() {
            if is_method(method) {
                f(path, method, op);
            }
        }
    }
}

fn is_method(key: &str) -> bool {
    matches!(
        key,
        "get" | "put" | "post" | "delete" | "patch" | "head" | "options" | "trace"
    )
}

/// The parameters `op` declares, by place and name (for tests).
#[cfg(test)]
fn parameter_names(op: &Value) -> Vec<(String, String)> {
    op["parameters"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|p| {
            (
                p["in"].as_str().unwrap().into(),
                p["name"].as_str().unwrap().into(),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `$ref` of the document names a schema it holds.
    fn refs(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::Object(m) => {
                if let Some(Value::String(r)) = m.get("$ref") {
                    out.push(r.clone());
                }
                m.values().for_each(|x| refs(x, out));
            }
            Value::Array(a) => a.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }

    #[test]
    fn operation_ids_are_unique_and_links_name_them() {
        let mut doc = document().clone();
        let mut ids = Vec::new();
        let mut links = Vec::new();
        for_each_operation(&mut doc, |path, method, op| {
            ids.push(op["operationId"].as_str().expect(path).to_string());
            for answer in op["responses"].as_object().unwrap().values() {
                for link in answer["links"]
                    .as_object()
                    .into_iter()
                    .flat_map(|l| l.values())
                {
                    links.push((
                        format!("{method} {path}"),
                        link["operationId"].as_str().unwrap().to_string(),
                    ));
                }
            }
        });
        let mut unique = ids.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), ids.len(), "{ids:?}");
        assert!(links.len() >= 15);
        for (from, to) in links {
            assert!(ids.contains(&to), "{from} links to {to}, no such operation");
        }
    }

    #[test]
    fn every_reference_resolves() {
        let doc = document();
        let mut all = Vec::new();
        refs(doc, &mut all);
        assert!(all.len() > 50);
        for r in all {
            let name = r.strip_prefix("#/components/schemas/").expect(&r);
            assert!(
                doc["components"]["schemas"].get(name).is_some(),
                "{r} dangles"
            );
        }
    }

    #[test]
    fn the_files_have_their_schemas_and_buildings_their_pattern() {
        let doc = document();
        let put = &doc["paths"]["/v1/buildings/{building}/map"]["put"];
        assert_eq!(
            put["requestBody"]["content"]["application/json"]["schema"],
            component("MapFile")
        );
        let pattern = &doc["components"]["schemas"]["BuildingId"]["pattern"];
        assert_eq!(pattern, "^[a-z0-9][a-z0-9_-]{0,63}$");
        let mut ops = 0;
        let mut doc = doc.clone();
        for_each_operation(&mut doc, |path, method, op| {
            ops += 1;
            let answers = op["responses"].as_object().unwrap();
            let declared = parameter_names(op);
            for (place, name) in &declared {
                assert!(
                    path.contains(&format!("{{{name}}}")) == (place == "path"),
                    "{method} {path}: {name} in {place}"
                );
            }
            for segment in path.split('/').filter(|s| s.starts_with('{')) {
                let name = segment.trim_matches(['{', '}']);
                assert!(
                    declared
                        .iter()
                        .any(|(place, n)| place == "path" && n == name),
                    "{method} {path}: {{{name}}} undeclared"
                );
            }
            if path.contains("{building}") {
                assert_eq!(op["parameters"][0]["schema"], component("BuildingId"));
                assert!(answers.contains_key("404"), "{method} {path}");
            }
            if path.starts_with("/v1/") {
                for status in ["401", "408", "429", "500"] {
                    assert!(
                        answers.contains_key(status),
                        "{method} {path} lacks {status}"
                    );
                }
            }
        });
        assert!(ops >= 40, "{ops} operations");
    }
}
