//! docs/PROTOCOL.md cannot drift from the code: every JSON example in it
//! (the ```json blocks, and the bodies of the ```http blocks) parses into
//! its wire type and prints back the same value.

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

use super::*;

const PROTOCOL: &str = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/PROTOCOL.md"));

/// The JSON values of the document's examples, with the line each starts.
fn examples() -> Vec<(usize, Value)> {
    let mut out = Vec::new();
    let mut block: Option<(usize, String, bool)> = None;
    for (i, line) in PROTOCOL.lines().enumerate() {
        let fence = line.trim_start();
        match &mut block {
            None if fence == "```json" => block = Some((i + 2, String::new(), true)),
            None if fence == "```http" => block = Some((i + 2, String::new(), false)),
            Some((start, text, is_json)) if fence == "```" => {
                // An HTTP block's body follows its blank line.
                let body = if *is_json {
                    text.as_str()
                } else {
                    text.split_once("\n\n").map_or("", |(_, b)| b)
                };
                let values = serde_json::Deserializer::from_str(body).into_iter::<Value>();
                for v in values {
                    let v = v.unwrap_or_else(|e| panic!("PROTOCOL.md:{start}: not JSON: {e}"));
                    out.push((*start, v));
                }
                block = None;
            }
            Some((_, text, _)) => {
                text.push_str(line);
                text.push('\n');
            }
            None => {}
        }
    }
    out
}

/// Numbers compare by value (`0` and `0.0` are the same number).
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x.as_f64() == y.as_f64(),
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

fn round_trip<T: DeserializeOwned + Serialize>(line: usize, v: &Value) -> &'static str {
    let typed: T = serde_json::from_value(v.clone()).unwrap_or_else(|e| {
        panic!(
            "PROTOCOL.md:{line}: does not parse as {}: {e}\n{v}",
            std::any::type_name::<T>()
        )
    });
    let back = serde_json::to_value(&typed).expect("serializes");
    assert!(
        same(&back, v),
        "PROTOCOL.md:{line}: {} prints back differently:\n doc:  {v}\n code: {back}",
        std::any::type_name::<T>()
    );
    std::any::type_name::<T>()
}

/// The wire type of an example, told by its fields.
fn check(line: usize, v: &Value) -> &'static str {
    let has = |k: &str| v.get(k).is_some();
    if let Some(kind) = v.get("type").and_then(Value::as_str) {
        return match kind {
            "hello" | "detections" => {
                let m = ClientMessage::parse(&v.to_string())
                    .unwrap_or_else(|e| panic!("PROTOCOL.md:{line}: {e}"));
                let back = serde_json::to_value(&m).expect("serializes");
                assert!(same(&back, v), "PROTOCOL.md:{line}: prints back as {back}");
                "ClientMessage"
            }
            _ => round_trip::<ServerMessage>(line, v),
        };
    }
    if has("recordings") {
        round_trip::<super::RecordingList>(line, v)
    } else if has("observations") && has("session") {
        round_trip::<super::RecordingInfo>(line, v)
    } else if has("dropped_queue_full") {
        round_trip::<WebhookDeliveries>(line, v)
    } else if has("secret") {
        round_trip::<WebhookCreated>(line, v)
    } else if has("url") && has("created_ms") {
        round_trip::<WebhookInfo>(line, v)
    } else if has("url") {
        round_trip::<CreateWebhook>(line, v)
    } else if has("occupants") {
        round_trip::<Occupants>(line, v)
    } else if has("admin") {
        round_trip::<Me>(line, v)
    } else if has("error") {
        round_trip::<ErrorBody>(line, v)
    } else if has("media_type") {
        round_trip::<PlanInfo>(line, v)
    } else if has("markers_added") {
        round_trip::<MapDiffOut>(line, v)
    } else if has("share_at_least") {
        round_trip::<FloorCoverage>(line, v)
    } else if has("close_pairs") && has("size_bytes") {
        round_trip::<MapPushed>(line, v)
    } else if has("close_pairs") {
        round_trip::<MapWarnings>(line, v)
    } else if has("moved") && has("missing") {
        round_trip::<MapHealth>(line, v)
    } else if has("fixes") {
        round_trip::<FixesOut>(line, v)
    } else if has("floor") {
        round_trip::<FixOut>(line, v)
    } else if has("detections") {
        round_trip::<LocateRequest>(line, v)
    } else if has("token") {
        round_trip::<TokenCreated>(line, v)
    } else if has("size_bytes") {
        round_trip::<MapVersion>(line, v)
    } else if has("created_ms") {
        round_trip::<Building>(line, v)
    } else if has("role") {
        round_trip::<CreateToken>(line, v)
    } else if has("id") && has("name") {
        round_trip::<CreateBuilding>(line, v)
    } else {
        panic!("PROTOCOL.md:{line}: an example of no known wire type: {v}")
    }
}

#[test]
fn every_json_example_of_the_protocol_is_a_wire_type_and_prints_back_the_same() {
    let examples = examples();
    let mut kinds: Vec<&str> = examples.iter().map(|(line, v)| check(*line, v)).collect();
    kinds.sort_unstable();
    kinds.dedup();
    // The document shows each of these; a dropped example would go unseen.
    for expected in [
        "ClientMessage",
        "ErrorBody",
        "FixOut",
        "LocateRequest",
        "TokenCreated",
        "MapVersion",
        "MapPushed",
        "Building",
        "CreateToken",
        "CreateBuilding",
        "ServerMessage",
        "PlanInfo",
        "MapDiffOut",
        "MapWarnings",
        "FloorCoverage",
        "MapHealth",
        "Me",
        "Occupants",
        "CreateWebhook",
        "WebhookCreated",
        "WebhookInfo",
        "WebhookDeliveries",
    ] {
        assert!(
            kinds.iter().any(|k| k.ends_with(expected)),
            "no example of {expected} in PROTOCOL.md ({kinds:?})"
        );
    }
}
