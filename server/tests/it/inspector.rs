//! The web map's server side through the router (`oneshot`): floor plans
//! (upload, checks, listing, the image with its headers, deletion, their
//! own body limit), the diff of two map versions, and the latest map's
//! warnings (close IDs, markers unseen since the push).

use std::sync::Arc;

use axum::body::Body;
use axum::http::{HeaderMap, Request, StatusCode};
use retroloc_proto::MapFile;
use retroloc_proto::map::MarkerFile;
use retroloc_proto::wire::{FixOut, LocateRequest, Role};
use retroloc_server::{AppState, Config};
use serde_json::Value;
use tower::ServiceExt;

use crate::support::*;

/// One request with any content type and body: status, headers, body.
async fn request(
    st: &AppState,
    method: &str,
    path: &str,
    token: Option<&str>,
    headers: &[(&str, &str)],
    body: Vec<u8>,
) -> (StatusCode, HeaderMap, Vec<u8>) {
    let mut req = Request::builder().method(method).uri(path);
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let res = retroloc_server::app(st.clone())
        .oneshot(req.body(Body::from(body)).unwrap())
        .await
        .unwrap();
    let (status, headers) = (res.status(), res.headers().clone());
    let bytes = axum::body::to_bytes(res.into_body(), usize::MAX)
        .await
        .unwrap();
    (status, headers, bytes.to_vec())
}

/// A plan upload: status and JSON body.
async fn put_plan(
    st: &AppState,
    token: &str,
    floor: &str,
    query: &str,
    content_type: &str,
    body: &[u8],
) -> (StatusCode, Value) {
    let (status, _, bytes) = request(
        st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/floors/{floor}/plan?{query}"),
        Some(token),
        &[("content-type", content_type)],
        body.to_vec(),
    )
    .await;
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

/// A PNG of noise (it does not compress: its size is about 3 bytes a
/// pixel).
fn png_plan(width: u32, height: u32) -> Vec<u8> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let img = image::RgbImage::from_fn(width, height, |_, _| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let [r, g, b, ..] = state.to_le_bytes();
        image::Rgb([r, g, b])
    });
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

const SVG_PLAN: &str = r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 1200 800"><rect width="1200" height="800" fill="#eee"/><path d="M0 0H1200V800H0Z" stroke="#333" fill="none"/></svg>"##;

/// The paper map's floor.
fn floor() -> String {
    scene().map.floors[0].id.clone()
}

#[tokio::test]
async fn floor_plans_are_stored_listed_served_and_deleted() {
    let st = state();
    let t = setup(&st).await;
    let floor = floor();
    let png = png_plan(300, 200);
    let query = "m_per_px=0.01&x_m=-0.5&y_m=3.25&rotation_deg=90";
    let (s, v) = put_plan(&st, ADMIN, &floor, query, "image/png", &png).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    assert_eq!(v["building"], BUILDING);
    assert_eq!(v["floor"], floor.as_str());
    assert_eq!(v["media_type"], "image/png");
    assert_eq!(
        (v["width_px"].as_f64(), v["height_px"].as_f64()),
        (Some(300.0), Some(200.0))
    );
    assert_eq!(
        (
            v["m_per_px"].as_f64(),
            v["x_m"].as_f64(),
            v["y_m"].as_f64(),
            v["rotation_deg"].as_f64()
        ),
        (Some(0.01), Some(-0.5), Some(3.25), Some(90.0))
    );
    assert_eq!(v["size_bytes"].as_u64(), Some(png.len() as u64));
    assert_eq!(v["sha256"].as_str().unwrap().len(), 64);
    assert!(v["created_ms"].as_u64().unwrap() > 0);

    // The read token lists and reads it, with the headers that keep an
    // image an image.
    let (s, list) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/plans"),
        Some(&t.read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{list}");
    assert_eq!(list.as_array().unwrap().len(), 1);
    assert_eq!(list[0], v);
    let path = format!("/v1/buildings/{BUILDING}/floors/{floor}/plan");
    let (s, h, body) = request(&st, "GET", &path, Some(&t.read), &[], vec![]).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(body, png);
    assert_eq!(h["content-type"], "image/png");
    assert_eq!(h["x-content-type-options"], "nosniff");
    assert_eq!(
        h["content-security-policy"],
        "default-src 'none'; style-src 'unsafe-inline'; sandbox"
    );
    let etag = h["etag"].to_str().unwrap().to_string();
    assert_eq!(etag, format!("\"{}\"", v["sha256"].as_str().unwrap()));
    let (s, h, body) = request(
        &st,
        "GET",
        &path,
        Some(&t.read),
        &[("if-none-match", &etag)],
        vec![],
    )
    .await;
    assert_eq!(s, StatusCode::NOT_MODIFIED);
    assert!(body.is_empty());
    assert_eq!(h["etag"], etag.as_str());
    // A submit token (a wearable's) may read its building's plans too; a
    // token of another building may not.
    let (s, _, _) = request(&st, "GET", &path, Some(&t.submit), &[], vec![]).await;
    assert_eq!(s, StatusCode::OK);
    call(
        &st,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(create_building("other")),
    )
    .await;
    let other = token(&st, "other", Role::Read).await;
    let (s, _, _) = request(&st, "GET", &path, Some(&other), &[], vec![]).await;
    assert_eq!(s, StatusCode::FORBIDDEN);

    // An SVG replaces it: 200, not 201.
    let (s, v) = put_plan(
        &st,
        ADMIN,
        &floor,
        "m_per_px=0.005",
        "image/svg+xml",
        SVG_PLAN.as_bytes(),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["media_type"], "image/svg+xml");
    assert_eq!(
        (v["width_px"].as_f64(), v["height_px"].as_f64()),
        (Some(1200.0), Some(800.0))
    );
    assert_eq!(
        (v["x_m"].as_f64(), v["rotation_deg"].as_f64()),
        (Some(0.0), Some(0.0))
    );
    let (s, h, body) = request(
        &st,
        "GET",
        &path,
        Some(&t.read),
        &[("if-none-match", &etag)],
        vec![],
    )
    .await;
    assert_eq!(s, StatusCode::OK, "a new image has a new ETag");
    assert_eq!(h["content-type"], "image/svg+xml");
    assert_eq!(body, SVG_PLAN.as_bytes());

    // Only the admin deletes.
    let (s, _, _) = request(&st, "DELETE", &path, Some(&t.read), &[], vec![]).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _, _) = request(&st, "DELETE", &path, Some(ADMIN), &[], vec![]).await;
    assert_eq!(s, StatusCode::NO_CONTENT);
    refused(
        call(&st, "GET", &path, Some(&t.read), None).await,
        StatusCode::NOT_FOUND,
        &format!("has no plan for floor \"{floor}\""),
    );
    let (_, list) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/plans"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(list, serde_json::json!([]));

    // Plans go with their building.
    put_plan(&st, ADMIN, &floor, "m_per_px=0.01", "image/png", &png).await;
    call(
        &st,
        "DELETE",
        &format!("/v1/buildings/{BUILDING}"),
        Some(ADMIN),
        None,
    )
    .await;
    setup(&st).await;
    let (_, list) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/plans"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(list, serde_json::json!([]));
}

#[tokio::test]
async fn the_new_routes_are_in_the_openapi_document() {
    let (s, v) = call(&state(), "GET", "/openapi.json", None, None).await;
    assert_eq!(s, StatusCode::OK);
    let paths = &v["paths"];
    for (path, method) in [
        ("/v1/buildings/{building}/floors/{floor}/plan", "put"),
        ("/v1/buildings/{building}/floors/{floor}/plan", "get"),
        ("/v1/buildings/{building}/floors/{floor}/plan", "delete"),
        ("/v1/buildings/{building}/plans", "get"),
        ("/v1/buildings/{building}/maps/{from}/diff/{to}", "get"),
        ("/v1/buildings/{building}/map/warnings", "get"),
        ("/v1/buildings/{building}/floors/{floor}/coverage", "get"),
    ] {
        assert!(paths[path][method].is_object(), "{method} {path}");
    }
    for schema in [
        "PlanInfo",
        "MapDiffOut",
        "MapDiff",
        "MapWarnings",
        "FloorCoverage",
    ] {
        assert!(v["components"]["schemas"][schema].is_object(), "{schema}");
    }
}

#[tokio::test]
async fn floor_plans_are_refused_naming_the_fault() {
    let st = state();
    let t = setup(&st).await;
    let floor = floor();
    let png = png_plan(64, 48);
    let ok = "m_per_px=0.01";
    let mut corrupt = png.clone();
    let n = corrupt.len();
    corrupt[n / 2] ^= 0x55;
    refused(
        put_plan(&st, ADMIN, &floor, ok, "image/png", &corrupt).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "plan: not a PNG: ",
    );
    refused(
        put_plan(&st, ADMIN, &floor, ok, "image/png", SVG_PLAN.as_bytes()).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "plan: not a PNG: ",
    );
    let script = SVG_PLAN.replace("<rect", "<script>fetch('/v1/buildings')</script><rect");
    refused(
        put_plan(&st, ADMIN, &floor, ok, "image/svg+xml", script.as_bytes()).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "plan: svg has a <script> element",
    );
    let handler = SVG_PLAN.replace("<rect", "<rect onmouseover=\"alert(1)\"");
    refused(
        put_plan(&st, ADMIN, &floor, ok, "image/svg+xml", handler.as_bytes()).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "has an event attribute onmouseover",
    );
    let external = SVG_PLAN.replace("<rect", "<image href=\"https://example.com/t.png\"/><rect");
    refused(
        put_plan(&st, ADMIN, &floor, ok, "image/svg+xml", external.as_bytes()).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "refers outside the file",
    );
    refused(
        put_plan(&st, ADMIN, "9F", ok, "image/png", &png).await,
        StatusCode::NOT_FOUND,
        "has no floor \"9F\" in its latest map (version 1",
    );
    refused(
        put_plan(&st, ADMIN, &floor, ok, "image/jpeg", &png).await,
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "Content-Type must be image/png or image/svg+xml, not \"image/jpeg\"",
    );
    refused(
        put_plan(&st, ADMIN, &floor, "x_m=1", "image/png", &png).await,
        StatusCode::BAD_REQUEST,
        "plan: m_per_px: required",
    );
    refused(
        put_plan(&st, ADMIN, &floor, "m_per_px=wide", "image/png", &png).await,
        StatusCode::BAD_REQUEST,
        "m_per_px",
    );
    refused(
        put_plan(&st, ADMIN, &floor, "m_per_px=-0.01", "image/png", &png).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "plan: m_per_px: must be a positive number",
    );
    refused(
        put_plan(&st, &t.read, &floor, ok, "image/png", &png).await,
        StatusCode::FORBIDDEN,
        "admin token",
    );
    refused(
        put_plan(&st, &t.submit, &floor, ok, "image/png", &png).await,
        StatusCode::FORBIDDEN,
        "admin token",
    );
    // Nothing was stored.
    let (_, list) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/plans"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(list, serde_json::json!([]));
    // A building without a map has no floors yet.
    call(
        &st,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(create_building("empty")),
    )
    .await;
    let (s, _, body) = request(
        &st,
        "PUT",
        "/v1/buildings/empty/floors/1F/plan?m_per_px=0.01",
        Some(ADMIN),
        &[("content-type", "image/png")],
        png.clone(),
    )
    .await;
    assert_eq!(
        s,
        StatusCode::CONFLICT,
        "{}",
        String::from_utf8_lossy(&body)
    );
}

fn state_with_limits(max_body_bytes: usize, max_plan_bytes: usize) -> AppState {
    let mut config = Config::local(std::env::temp_dir().join("unused"));
    config.admin_token = Some(ADMIN.into());
    config.pool_size = 1;
    config.max_body_bytes = max_body_bytes;
    config.max_plan_bytes = max_plan_bytes;
    AppState::new(
        config,
        Arc::new(retroloc_server::store::SqliteStore::in_memory().unwrap()),
    )
}

#[tokio::test]
async fn floor_plans_have_their_own_body_limit() {
    let png = png_plan(400, 300);
    assert!(png.len() > 100_000, "{} bytes", png.len());
    // A plan larger than the general body limit passes under its own.
    let st = state_with_limits(map_json().len() + 1000, 1 << 20);
    setup(&st).await;
    let (s, v) = put_plan(&st, ADMIN, &floor(), "m_per_px=0.01", "image/png", &png).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    // Other routes keep the general limit.
    let (s, _, _) = request(
        &st,
        "POST",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        &[("content-type", "application/json")],
        vec![b' '; 200_000],
    )
    .await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE);
    // And a plan over its limit is refused naming the setting.
    let st = state_with_limits(8 << 20, 50_000);
    setup(&st).await;
    refused(
        put_plan(&st, ADMIN, &floor(), "m_per_px=0.01", "image/png", &png).await,
        StatusCode::PAYLOAD_TOO_LARGE,
        "larger than this server's 50000 bytes (--max-plan-bytes)",
    );
}

/// The paper map with marker `moved` shifted 5 cm along x and a marker of
/// ID `added` put beside the others.
fn edited_map(moved: u64, added: u64) -> String {
    let mut map = MapFile::from_map(&scene().map);
    let markers = &mut map.floors[0].markers;
    let m = markers.iter_mut().find(|m| m.id == moved).unwrap();
    m.position_m[0] += 0.05;
    let template = markers[0].clone();
    markers.push(MarkerFile {
        id: added,
        position_m: [2.0, 2.0, template.position_m[2]],
        ..template
    });
    serde_json::to_string(&map).unwrap()
}

/// The paper map's IDs, increasing.
fn paper_ids() -> Vec<u64> {
    let mut ids: Vec<u64> = scene().map.markers.iter().map(|m| m.id).collect();
    ids.sort_unstable();
    ids
}

/// An ID of the grid that the paper map does not hold, one cell from
/// the map's first ID.
fn new_id() -> u64 {
    let ids = paper_ids();
    let near = ids[0] ^ 1;
    assert!(!ids.contains(&near));
    near
}

async fn push(st: &AppState, body: String) -> u64 {
    let (s, v) = call(
        st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(body),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    v["version"].as_u64().unwrap()
}

#[tokio::test]
async fn a_push_warns_of_marker_ids_too_alike_and_stores_the_map_all_the_same() {
    let st = state();
    setup(&st).await;
    let map_route = format!("/v1/buildings/{BUILDING}/map");
    // The paper map's IDs were chosen 3 apart: nothing to warn of.
    let clean = serde_json::to_string(&MapFile::from_map(&scene().map)).unwrap();
    let (s, v) = call(&st, "PUT", &map_route, Some(ADMIN), Some(clean)).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    assert_eq!(v["version"], 2);
    assert_eq!(
        (&v["close_pairs"], &v["close_pairs_total"], &v["warnings"]),
        (
            &serde_json::json!([]),
            &serde_json::json!(0),
            &serde_json::json!([])
        )
    );
    assert!(v["size_bytes"].as_u64().unwrap() > 0);
    // An added ID one cell from the first: warned of, by both IDs, and
    // stored (the new version is live).
    let all = paper_ids();
    let added = new_id();
    let (s, v) = call(
        &st,
        "PUT",
        &map_route,
        Some(ADMIN),
        Some(edited_map(all[5], added)),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    assert_eq!(v["version"], 3);
    let (a, b) = (all[0].min(added), all[0].max(added));
    assert_eq!(
        v["close_pairs"][0],
        serde_json::json!({"grid": 4, "a": a, "b": b, "distance": 1})
    );
    let total = v["close_pairs_total"].as_u64().unwrap();
    assert_eq!(total, v["close_pairs"].as_array().unwrap().len() as u64);
    let warnings = v["warnings"].as_array().unwrap();
    assert_eq!(warnings.len() as u64, total);
    let first = warnings[0].as_str().unwrap();
    assert!(
        first.contains(&format!("marker IDs {a} and {b} (grid 4) differ in 1 cell")),
        "{first}"
    );
    let (s, latest) = call(&st, "GET", &map_route, Some(ADMIN), None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(
        latest.to_string().contains(&format!("\"id\":{added}")),
        "{latest}"
    );
}

#[tokio::test]
async fn the_diff_of_two_pushed_versions_names_the_move_and_the_addition() {
    let st = state();
    let t = setup(&st).await;
    let moved = paper_ids()[5];
    let added = new_id();
    assert_eq!(push(&st, edited_map(moved, added)).await, 2);
    let (s, d) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/maps/1/diff/2"),
        Some(&t.read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{d}");
    assert_eq!(
        (d["building"].as_str(), d["from"].as_u64(), d["to"].as_u64()),
        (Some(BUILDING), Some(1), Some(2))
    );
    let moves = d["markers_moved"].as_array().unwrap();
    assert_eq!(moves.len(), 1, "{d}");
    assert_eq!(moves[0]["id"], moved);
    assert_eq!(moves[0]["distance_m"].as_f64(), Some(0.05));
    assert_eq!(moves[0]["rotation_deg"].as_f64(), Some(0.0));
    assert_eq!(moves[0]["floor"], floor().as_str());
    let added_list = d["markers_added"].as_array().unwrap();
    assert_eq!(added_list.len(), 1);
    assert_eq!(added_list[0]["id"], added);
    assert_eq!(added_list[0]["position_m"][0].as_f64(), Some(2.0));
    for empty in [
        "markers_removed",
        "markers_type_changed",
        "markers_floor_changed",
        "floors_added",
        "floors_removed",
        "floors_changed",
        "zones_added",
        "zones_removed",
        "zones_changed",
        "marker_types_added",
        "marker_types_removed",
        "marker_types_changed",
    ] {
        assert_eq!(d[empty], serde_json::json!([]), "{empty}: {d}");
    }
    assert_eq!(
        d["markers_unchanged"].as_u64(),
        Some(paper_ids().len() as u64 - 1)
    );
    // The other way round: the added marker was removed.
    let (_, r) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/maps/2/diff/1"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(r["markers_removed"][0]["id"], added);
    assert_eq!(r["markers_moved"][0]["distance_m"].as_f64(), Some(0.05));
    // A version the building does not have is named; a wearable's token
    // is not a reader's.
    refused(
        call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}/maps/1/diff/9"),
            Some(&t.read),
            None,
        )
        .await,
        StatusCode::NOT_FOUND,
        "has no map version 9",
    );
    refused(
        call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}/maps/1/diff/2"),
            Some(&t.submit),
            None,
        )
        .await,
        StatusCode::FORBIDDEN,
        "needs a \"read\" token",
    );
}

/// Locates pair `i` as `user` (its fix goes to the feed); the markers it
/// used.
async fn locate(st: &AppState, submit: &str, i: usize, user: &str) -> Vec<u64> {
    let body = LocateRequest {
        camera: Some(camera()),
        detections: detect(&pair(i)),
        capture_ms: Some(1000 + i as u64),
        user: Some(user.into()),
    };
    let (s, v) = call(
        st,
        "POST",
        &format!("/v1/buildings/{BUILDING}/locate"),
        Some(submit),
        Some(to_json(&body)),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let used: Vec<u64> = serde_json::from_value(v["markers"].clone()).unwrap();
    assert!(!used.is_empty(), "{v}");
    used
}

async fn warnings(st: &AppState, read: &str, query: &str) -> Value {
    let (s, w) = call(
        st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/map/warnings{query}"),
        Some(read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{w}");
    w
}

fn ids_of(v: &Value) -> Vec<u64> {
    serde_json::from_value(v.clone()).unwrap()
}

#[tokio::test]
async fn warnings_name_markers_unseen_since_the_push_until_a_fix_uses_them() {
    let st = state();
    let t = setup(&st).await;
    let all = paper_ids();
    let w = warnings(&st, &t.read, "").await;
    assert_eq!(w["map_version"], 1);
    assert_eq!(
        w["min_distance"], 3,
        "the default of `retroloc ids --check`"
    );
    assert_eq!(ids_of(&w["unseen"]), all);
    assert_eq!(w["seen"], serde_json::json!([]));
    assert_eq!(w["fixes_counted"], 0);
    // The paper map's IDs were chosen 3 apart.
    assert_eq!(w["close_pairs"], serde_json::json!([]));
    assert_eq!(w["grids"][0]["markers"].as_u64(), Some(all.len() as u64));
    assert!(w["grids"][0]["min_distance"].as_u64().unwrap() >= 3);

    // A fix uses some markers: they are seen, the others still unseen.
    let used = locate(&st, &t.submit, 0, "walker").await;
    let w = warnings(&st, &t.read, "").await;
    assert_eq!(w["fixes_counted"], 1);
    let seen: Vec<u64> = w["seen"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["id"].as_u64().unwrap())
        .collect();
    let mut expected = used.clone();
    expected.sort_unstable();
    assert_eq!(seen, expected);
    assert!(
        w["seen"]
            .as_array()
            .unwrap()
            .iter()
            .all(|m| m["fixes"] == 1 && m["last_ms"].as_u64() > Some(0))
    );
    let unseen = ids_of(&w["unseen"]);
    assert_eq!(unseen.len(), all.len() - used.len());
    assert!(used.iter().all(|id| !unseen.contains(id)));
    // A fix from another replica (arriving over the bus into the feed)
    // counts alike.
    let hub = st.hub(BUILDING).await.unwrap();
    let mut remote = FixOut::without_fix(BUILDING, 1, None, 0);
    remote.user = Some("elsewhere".into());
    remote.markers = vec![unseen[0]];
    remote.answer_ms = 42;
    hub.receive(Arc::new(remote));
    let w = warnings(&st, &t.read, "").await;
    assert_eq!(w["fixes_counted"], 2);
    assert!(!ids_of(&w["unseen"]).contains(&unseen[0]));

    // A new version: every marker is unseen again until a fix of it.
    let added = new_id();
    assert_eq!(push(&st, edited_map(all[5], added)).await, 2);
    let w = warnings(&st, &t.read, "").await;
    assert_eq!(w["map_version"], 2);
    assert_eq!(w["fixes_counted"], 0);
    let mut with_added = all.clone();
    with_added.push(added);
    with_added.sort_unstable();
    assert_eq!(ids_of(&w["unseen"]), with_added);
    // The added ID is one cell from the first: the closest pair (and the
    // only pairs are the added ID's, the others were chosen 3 apart).
    assert_eq!(
        w["close_pairs"][0],
        serde_json::json!({"grid": 4, "a": all[0].min(added), "b": all[0].max(added), "distance": 1})
    );
    let pairs = w["close_pairs"].as_array().unwrap();
    assert!(
        pairs.iter().all(|p| p["a"] == added || p["b"] == added),
        "{pairs:?}"
    );
    assert_eq!(w["close_pairs_total"].as_u64(), Some(pairs.len() as u64));
    let used = locate(&st, &t.submit, 1, "walker").await;
    let w = warnings(&st, &t.read, "").await;
    assert_eq!(w["fixes_counted"], 1);
    assert!(used.iter().all(|id| !ids_of(&w["unseen"]).contains(id)));

    // Any distance: every pair of the grid below it is counted, the
    // closest listed first.
    let w = warnings(&st, &t.read, "?min_distance=13").await;
    let n = with_added.len();
    assert_eq!(
        w["close_pairs_total"].as_u64(),
        Some((n * (n - 1) / 2) as u64)
    );
    assert_eq!(w["close_pairs"][0]["distance"], 1);
    refused(
        call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}/map/warnings?min_distance=far"),
            Some(&t.read),
            None,
        )
        .await,
        StatusCode::BAD_REQUEST,
        "min_distance",
    );
    refused(
        call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}/map/warnings"),
            Some(&t.submit),
            None,
        )
        .await,
        StatusCode::FORBIDDEN,
        "needs a \"read\" token",
    );
}
