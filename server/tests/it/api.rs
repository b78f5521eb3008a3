//! The HTTP API through the router (`oneshot`): buildings, maps, tokens,
//! every auth refusal, bad inputs, stateless locate, operations.

use axum::http::StatusCode;
use retroloc_proto::wire::{LocateRequest, Role};
use serde_json::{Value, json};

use crate::support::*;

#[track_caller]
fn check_error(got: (StatusCode, Value), status: StatusCode, needle: &str) {
    assert_eq!(got.0, status, "{}", got.1);
    let msg = got.1["message"].as_str().unwrap_or_default();
    assert!(msg.contains(needle), "message {msg:?} lacks {needle:?}");
}

#[tokio::test]
async fn buildings_and_map_versions() {
    let st = state();
    setup(&st).await;
    let (s, v) = call(&st, "GET", "/v1/buildings", Some(ADMIN), None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v[0]["id"], BUILDING);
    assert_eq!(v[0]["map_version"], 1);
    let (s, v) = call(
        &st,
        "POST",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(map_json()),
    )
    .await;
    assert_eq!((s, v["version"].clone()), (StatusCode::CREATED, json!(2)));
    let (_, v) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/maps"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(v.as_array().unwrap().len(), 2);
    let (s, v) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/maps/1"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["building"], BUILDING);
    check_error(
        call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}/maps/9"),
            Some(ADMIN),
            None,
        )
        .await,
        StatusCode::NOT_FOUND,
        "no map version 9",
    );
    check_error(
        call(
            &st,
            "POST",
            "/v1/buildings",
            Some(ADMIN),
            Some(create_building(BUILDING)),
        )
        .await,
        StatusCode::CONFLICT,
        "exists",
    );
    check_error(
        call(
            &st,
            "POST",
            "/v1/buildings",
            Some(ADMIN),
            Some(create_building("Bad Id")),
        )
        .await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "id:",
    );
    let (s, _) = call(
        &st,
        "DELETE",
        &format!("/v1/buildings/{BUILDING}"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NO_CONTENT);
    check_error(
        call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}"),
            Some(ADMIN),
            None,
        )
        .await,
        StatusCode::NOT_FOUND,
        "no building",
    );
}

#[tokio::test]
async fn bad_maps_name_the_place() {
    let st = state();
    setup(&st).await;
    let path = format!("/v1/buildings/{BUILDING}/map");
    check_error(
        call(
            &st,
            "PUT",
            &path,
            Some(ADMIN),
            Some("{\"building\": ".into()),
        )
        .await,
        StatusCode::BAD_REQUEST,
        "map: not JSON",
    );
    let mut map: Value = serde_json::from_str(&map_json()).unwrap();
    map["floors"][0]["markers"][3]["type"] = json!("tiny");
    check_error(
        call(&st, "PUT", &path, Some(ADMIN), Some(map.to_string())).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "floors[0].markers[3].type: unknown marker type \"tiny\"",
    );
    let mut other: Value = serde_json::from_str(&map_json()).unwrap();
    other["building"] = json!("elsewhere");
    check_error(
        call(&st, "PUT", &path, Some(ADMIN), Some(other.to_string())).await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "is for \"elsewhere\"",
    );
    // Nothing was stored by the refused pushes.
    let (_, v) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/maps"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(v.as_array().unwrap().len(), 1);
}

#[tokio::test]
async fn auth_refusals_across_buildings_and_roles() {
    let st = state();
    let a = setup(&st).await;
    call(
        &st,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(create_building("other")),
    )
    .await;
    let other_read = token(&st, "other", Role::Read).await;
    let other_submit = token(&st, "other", Role::Submit).await;
    let b = BUILDING;
    let locate = Some(to_json(&LocateRequest {
        camera: None,
        detections: vec![],
        capture_ms: None,
        user: None,
    }));
    type Case<'a> = (&'a str, String, Option<&'a str>, Option<String>, StatusCode);
    let cases: Vec<Case> = vec![
        (
            "GET",
            "/v1/buildings".into(),
            None,
            None,
            StatusCode::UNAUTHORIZED,
        ),
        (
            "GET",
            "/v1/buildings".into(),
            Some("nonsense"),
            None,
            StatusCode::UNAUTHORIZED,
        ),
        (
            "GET",
            "/v1/buildings".into(),
            Some(&a.read),
            None,
            StatusCode::FORBIDDEN,
        ),
        (
            "PUT",
            format!("/v1/buildings/{b}/map"),
            Some(&a.submit),
            Some(map_json()),
            StatusCode::FORBIDDEN,
        ),
        (
            "POST",
            format!("/v1/buildings/{b}/tokens"),
            Some(&a.read),
            Some(create_token(Role::Read)),
            StatusCode::FORBIDDEN,
        ),
        (
            "DELETE",
            format!("/v1/buildings/{b}"),
            Some(&a.submit),
            None,
            StatusCode::FORBIDDEN,
        ),
        (
            "GET",
            format!("/v1/buildings/{b}/fixes"),
            Some(&a.submit),
            None,
            StatusCode::FORBIDDEN,
        ),
        (
            "POST",
            format!("/v1/buildings/{b}/locate"),
            Some(&a.read),
            locate.clone(),
            StatusCode::FORBIDDEN,
        ),
        (
            "GET",
            format!("/v1/buildings/{b}/fixes"),
            Some(&other_read),
            None,
            StatusCode::FORBIDDEN,
        ),
        (
            "GET",
            format!("/v1/buildings/{b}/fixes/u1"),
            Some(&other_read),
            None,
            StatusCode::FORBIDDEN,
        ),
        (
            "GET",
            format!("/v1/buildings/{b}/map"),
            Some(&other_read),
            None,
            StatusCode::FORBIDDEN,
        ),
        (
            "GET",
            format!("/v1/buildings/{b}"),
            Some(&other_submit),
            None,
            StatusCode::FORBIDDEN,
        ),
        (
            "POST",
            format!("/v1/buildings/{b}/locate"),
            Some(&other_submit),
            locate.clone(),
            StatusCode::FORBIDDEN,
        ),
        (
            "GET",
            format!("/v1/buildings/{b}/feed"),
            Some(&other_read),
            None,
            StatusCode::FORBIDDEN,
        ),
    ];
    for (method, path, token, body, want) in cases {
        let (s, v) = call(&st, method, &path, token, body).await;
        assert_eq!(s, want, "{method} {path}: {v}");
        assert!(v["message"].as_str().is_some_and(|m| !m.is_empty()), "{v}");
    }
    // The right tokens pass.
    let (s, _) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{b}/fixes"),
        Some(&a.read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    let (s, _) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{b}/map"),
        Some(&a.submit),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    // A revoked token is refused.
    let (_, list) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{b}/tokens"),
        Some(ADMIN),
        None,
    )
    .await;
    // Two tokens made in one millisecond list in either order: pick the
    // read token by its role.
    let reads: Vec<_> = list
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["role"] == "read")
        .collect();
    assert_eq!(reads.len(), 1, "{list}");
    let id = reads[0]["id"].as_str().unwrap().to_string();
    assert!(
        list.to_string().find(&a.read).is_none(),
        "secrets are never listed"
    );
    let (s, _) = call(
        &st,
        "DELETE",
        &format!("/v1/buildings/{b}/tokens/{id}"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::NO_CONTENT);
    let (s, _) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{b}/fixes"),
        Some(&a.read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
}

#[tokio::test]
async fn stateless_locate_matches_truth() {
    let st = state();
    let a = setup(&st).await;
    let p = pair(0);
    let body = LocateRequest {
        camera: Some(camera()),
        detections: detect(&p),
        capture_ms: Some(1000),
        user: Some("walker".into()),
    };
    let (s, v) = call(
        &st,
        "POST",
        &format!("/v1/buildings/{BUILDING}/locate"),
        Some(&a.submit),
        Some(to_json(&body)),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let pos: [f64; 3] = serde_json::from_value(v["position_m"].clone()).unwrap();
    assert!(
        distance(pos, p.truth.position_m) < 0.05,
        "{pos:?} vs {:?}",
        p.truth.position_m
    );
    assert_eq!(v["floor"]["id"], p.truth.floor);
    assert_eq!(v["covariance"].as_array().unwrap().len(), 36);
    assert!(v["accuracy_radius_m"].as_f64().unwrap() > 0.0);
    assert_eq!(v["capture_ms"], 1000);
    // It became the user's current fix.
    let (s, f) = call(
        &st,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes/walker"),
        Some(&a.read),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(f["position_m"], v["position_m"]);

    // Bad inputs name the place.
    let path = format!("/v1/buildings/{BUILDING}/locate");
    let no_detections = LocateRequest {
        camera: None,
        detections: vec![],
        capture_ms: None,
        user: None,
    };
    check_error(
        call(
            &st,
            "POST",
            &path,
            Some(&a.submit),
            Some(r#"{"detections": [{"id": 1}]}"#.into()),
        )
        .await,
        StatusCode::BAD_REQUEST,
        "body.detections[0]",
    );
    check_error(
        call(
            &st,
            "POST",
            &path,
            Some(&a.submit),
            Some(to_json(&no_detections)),
        )
        .await,
        StatusCode::UNPROCESSABLE_ENTITY,
        "body.camera: required",
    );
    let (s, v) = call(
        &st,
        "POST",
        &path,
        Some(&a.submit),
        Some(to_json(&LocateRequest {
            camera: Some(camera()),
            ..no_detections.clone()
        })),
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["position_m"], Value::Null);
    assert_eq!(v["reason"], "no markers detected");
}

#[tokio::test]
async fn frame_pair_locate_with_default_camera() {
    let st = state();
    let a = setup(&st).await;
    put_camera(&st).await;
    let p = pair(1);
    for thin in [false, true] {
        let req = axum::http::Request::post(format!("/v1/buildings/{BUILDING}/locate/pair"))
            .header("authorization", format!("Bearer {}", a.submit))
            .body(axum::body::Body::from(pair_message(&p, 3, 5, thin)))
            .unwrap();
        let res = tower::ServiceExt::oneshot(retroloc_server::app(st.clone()), req)
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::OK);
        let v: Value = serde_json::from_slice(
            &axum::body::to_bytes(res.into_body(), usize::MAX)
                .await
                .unwrap(),
        )
        .unwrap();
        let pos: [f64; 3] = serde_json::from_value(v["position_m"].clone()).unwrap();
        assert!(
            distance(pos, p.truth.position_m) < 0.05,
            "thin {thin}: {pos:?} vs {:?}",
            p.truth.position_m
        );
        assert_eq!(v["seq"], 3);
    }
}

#[tokio::test]
async fn malformed_thin_pairs_are_refused_naming_the_fault() {
    use retroloc_core::detect::{DiffQuantizer, ThinPair, ThinPixels, ThinSpan};
    let st = state();
    let a = setup(&st).await;
    put_camera(&st).await;
    let post = |body: Vec<u8>| {
        let st = st.clone();
        let token = a.submit.clone();
        async move {
            let req = axum::http::Request::post(format!("/v1/buildings/{BUILDING}/locate/pair"))
                .header("authorization", format!("Bearer {token}"))
                .body(axum::body::Body::from(body))
                .unwrap();
            let res = tower::ServiceExt::oneshot(retroloc_server::app(st), req)
                .await
                .unwrap();
            let status = res.status();
            let body = axum::body::to_bytes(res.into_body(), usize::MAX)
                .await
                .unwrap();
            (status, String::from_utf8_lossy(&body).into_owned())
        }
    };
    let cam = camera();
    let thin = |spans: Vec<ThinSpan>, pixels: usize| ThinPair {
        width: cam.width as u16,
        height: cam.height as u16,
        half_resolution: true,
        saturated_px: 0,
        candidates: vec![],
        spans,
        pixels: ThinPixels::Frames {
            on: vec![7; pixels],
            off: vec![3; pixels],
        },
    };
    let message = |t: &ThinPair| {
        retroloc_proto::wire::PairMessage::thin(0, 1, t)
            .unwrap()
            .to_bytes()
    };
    // A span past the frame's edge.
    let outside = thin(
        vec![ThinSpan {
            y: 10,
            x0: cam.width as u16 - 2,
            len: 5,
        }],
        5,
    );
    let (status, text) = post(message(&outside)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{text}");
    assert!(
        text.contains("span 0 (row 10, 5 pixels from column"),
        "{text}"
    );
    // A difference quantizer too coarse to reach full scale.
    let mut coded = thin(
        vec![ThinSpan {
            y: 10,
            x0: 20,
            len: 5,
        }],
        5,
    );
    coded.pixels = ThinPixels::Difference {
        quantizer: DiffQuantizer::default(),
        codes: vec![127, 128, 140, 255, 0],
        ambient: vec![],
    };
    let (status, text) = post(message(&coded)).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let mut coarse = message(&coded);
    // The thin section's step byte, after the 28-byte header and its flags.
    coarse[29] = 5;
    let (status, text) = post(coarse).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{text}");
    assert!(text.contains("difference step 5 is under 13"), "{text}");
    // Ambient levels are answered; a level over the scale is refused.
    let blocks = coded.ambient_blocks();
    if let ThinPixels::Difference { ambient, .. } = &mut coded.pixels {
        *ambient = vec![3; blocks];
    }
    let (status, text) = post(message(&coded)).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    if let ThinPixels::Difference { ambient, .. } = &mut coded.pixels {
        ambient[2] = 9;
    }
    let over = retroloc_proto::wire::PairMessage::thin(0, 0, &coded)
        .unwrap_err()
        .to_string();
    assert!(over.contains("block 2's level 9 is over 8"), "{over}");
    // A level bit without the difference's.
    let mut alone = message(&thin(vec![], 0));
    alone[28] |= 4;
    let (status, text) = post(alone).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{text}");
    assert!(text.contains("unknown flags"), "{text}");
    // A body that is not Zstandard.
    let mut junk = message(&thin(vec![], 0));
    junk.truncate(28 + 12);
    junk.extend_from_slice(b"not zstd");
    let (status, text) = post(junk).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{text}");
    assert!(
        text.contains("pair: thin: body does not decompress"),
        "{text}"
    );
    // The server goes on: an empty thin pair is a pair without markers.
    let (status, text) = post(message(&thin(vec![], 0))).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    assert!(text.contains("no markers detected"), "{text}");
}

#[tokio::test]
async fn operations_routes() {
    let st = state();
    assert_eq!(
        call(&st, "GET", "/livez", None, None).await.0,
        StatusCode::OK
    );
    assert_eq!(
        call(&st, "GET", "/readyz", None, None).await.0,
        StatusCode::OK
    );
    let (s, v) = call(&st, "GET", "/openapi.json", None, None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(
        v["paths"]["/v1/buildings/{building}/locate"]["post"].is_object(),
        "{v}"
    );
    assert!(v["components"]["schemas"]["FixOut"].is_object());
    let (s, v) = call(&st, "GET", "/metrics", None, None).await;
    assert_eq!(s, StatusCode::OK);
    let text = v.as_str().unwrap();
    assert!(text.contains("retroloc_solve_seconds_bucket"), "{text}");
    assert!(text.contains("retroloc_sessions"));
    st.shutdown().trigger();
    assert_eq!(
        call(&st, "GET", "/readyz", None, None).await.0,
        StatusCode::SERVICE_UNAVAILABLE
    );
}

#[tokio::test]
async fn body_limit_is_enforced() {
    let mut config = retroloc_server::Config::local(std::env::temp_dir());
    config.admin_token = Some(ADMIN.into());
    config.max_body_bytes = 1000;
    let st = retroloc_server::AppState::new(
        config,
        std::sync::Arc::new(retroloc_server::store::SqliteStore::in_memory().unwrap()),
    );
    call(
        &st,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(create_building(BUILDING)),
    )
    .await;
    let (s, _) = call(
        &st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(map_json()),
    )
    .await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE);
}

fn png(width: u32, height: u32, data: &[u8]) -> Vec<u8> {
    let img = image::GrayImage::from_raw(width, height, data.to_vec()).unwrap();
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

#[tokio::test]
async fn frame_pair_locate_as_multipart_png() {
    let st = state();
    let a = setup(&st).await;
    let p = pair(2);
    let boundary = "XbOuNdArYx";
    let mut body = Vec::new();
    let mut part = |name: &str, file: bool, data: &[u8]| {
        let disp = if file {
            format!(
                "form-data; name=\"{name}\"; filename=\"{name}.png\"\r\nContent-Type: image/png"
            )
        } else {
            format!("form-data; name=\"{name}\"")
        };
        body.extend_from_slice(
            format!("--{boundary}\r\nContent-Disposition: {disp}\r\n\r\n").as_bytes(),
        );
        body.extend_from_slice(data);
        body.extend_from_slice(b"\r\n");
    };
    part("camera", false, camera_json().as_bytes());
    part("seq", false, b"42");
    part("on", true, &png(p.width, p.height, &p.on));
    part("off", true, &png(p.width, p.height, &p.off));
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    let req = axum::http::Request::post(format!("/v1/buildings/{BUILDING}/locate/pair?user=pat"))
        .header("authorization", format!("Bearer {}", a.submit))
        .header(
            "content-type",
            format!("multipart/form-data; boundary={boundary}"),
        )
        .body(axum::body::Body::from(body))
        .unwrap();
    let res = tower::ServiceExt::oneshot(retroloc_server::app(st.clone()), req)
        .await
        .unwrap();
    let status = res.status();
    let v: Value = serde_json::from_slice(
        &axum::body::to_bytes(res.into_body(), usize::MAX)
            .await
            .unwrap(),
    )
    .unwrap();
    assert_eq!(status, StatusCode::OK, "{v}");
    let pos: [f64; 3] = serde_json::from_value(v["position_m"].clone()).unwrap();
    assert!(
        distance(pos, p.truth.position_m) < 0.05,
        "{pos:?} vs {:?}",
        p.truth.position_m
    );
    assert_eq!(
        (v["seq"].clone(), v["user"].clone()),
        (json!(42), json!("pat"))
    );
}

#[tokio::test]
async fn a_feed_rate_outside_its_range_is_refused_by_name() {
    let st = state();
    let a = setup(&st).await;
    for bad in ["0", "61", "fast", "-2"] {
        let (s, v) = call(
            &st,
            "GET",
            &format!("/v1/buildings/{BUILDING}/events?max_hz={bad}"),
            Some(&a.read),
            None,
        )
        .await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{bad}: {v}");
        assert!(v.to_string().contains("max_hz"), "{bad}: {v}");
    }
    // A rate in range opens the stream (its head only: it never ends).
    let req = axum::http::Request::builder()
        .uri(format!("/v1/buildings/{BUILDING}/events?max_hz=4"))
        .header("authorization", format!("Bearer {}", a.read))
        .body(axum::body::Body::empty())
        .unwrap();
    let res = tower::ServiceExt::oneshot(retroloc_server::app(st.clone()), req)
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::OK);
}
