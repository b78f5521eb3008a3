//! Shared test fixtures: a server state over an in-memory store, the
//! paper scene's map and camera, a tiny HTTP/1.1 client, a WebSocket client.

use std::net::SocketAddr;
use std::sync::{Arc, OnceLock};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use futures_util::{SinkExt, StreamExt};
use retroloc_core::detect::{Detector, DetectorConfig, GrayFrame};
use retroloc_proto::wire::{ClientMessage, CreateBuilding, CreateToken, Hello, Role};
use retroloc_proto::{CameraFile, DetectionRecord, MapFile};
use retroloc_server::store::SqliteStore;
use retroloc_server::{AppState, Config};
use retroloc_sim::{RenderedPair, Scene};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tower::ServiceExt;

pub const ADMIN: &str = "admin-secret";
pub const BUILDING: &str = "paper-lab";
pub const SEED: u64 = 7;

pub fn scene() -> &'static Scene {
    static SCENE: OnceLock<Scene> = OnceLock::new();
    SCENE.get_or_init(|| Scene::builtin("paper").expect("paper scene"))
}

pub fn map_json() -> String {
    serde_json::to_string(&MapFile::from_map(&scene().map)).unwrap()
}

/// The paper scene's camera.
pub fn camera() -> CameraFile {
    CameraFile::from_model(&scene().camera)
}

/// The paper scene's camera as a `camera.json` text.
pub fn camera_json() -> String {
    to_json(&camera())
}

/// A body or message of the wire as JSON text.
pub fn to_json(value: &impl serde::Serialize) -> String {
    serde_json::to_string(value).unwrap()
}

/// The hello of `user` to [`BUILDING`] with the paper camera.
pub fn hello(user: &str) -> ClientMessage {
    ClientMessage::Hello(Hello {
        building: BUILDING.into(),
        user: user.into(),
        camera: Some(camera()),
        record: false,
    })
}

/// The body that creates the building `id` (without a name).
pub fn create_building(id: &str) -> String {
    to_json(&CreateBuilding {
        id: id.into(),
        name: String::new(),
    })
}

/// Rendered pairs of the paper walk, cached across tests.
pub fn pair(index: usize) -> Arc<RenderedPair> {
    static PAIRS: OnceLock<std::sync::Mutex<std::collections::HashMap<usize, Arc<RenderedPair>>>> =
        OnceLock::new();
    let cache = PAIRS.get_or_init(Default::default);
    if let Some(p) = cache.lock().unwrap().get(&index) {
        return Arc::clone(p);
    }
    let p = Arc::new(scene().render_pair(index, SEED).unwrap());
    cache.lock().unwrap().insert(index, Arc::clone(&p));
    p
}

/// The detections of a pair, by the real detector (as a wearable would).
pub fn detect(p: &RenderedPair) -> Vec<DetectionRecord> {
    let mut d = Detector::new(DetectorConfig::default());
    d.set_camera(Some(&scene().camera));
    d.set_map(&scene().map);
    let (w, h) = (p.width as usize, p.height as usize);
    let on = GrayFrame::packed(&p.on, w, h).unwrap();
    let off = GrayFrame::packed(&p.off, w, h).unwrap();
    d.detect(&on, &off)
        .unwrap()
        .detections
        .iter()
        .map(|d| DetectionRecord {
            id: d.id,
            grid: d.grid,
            corners_px: d.corners_px.map(|p| [p.x, p.y]),
            score: d.score,
            corner_sigma_px: Some(d.corner_sigma_px),
            guided: d.guided,
        })
        .collect()
}

/// A pair's frame-pair message: raw, or thin (segmented by a wearable's
/// detector with the scene's camera).
pub fn pair_message(p: &RenderedPair, seq: u64, capture_ms: u64, thin: bool) -> Vec<u8> {
    if !thin {
        let frames = retroloc_proto::wire::PairFrames::raw(p.on.clone(), p.off.clone());
        let msg = retroloc_proto::wire::PairMessage {
            capture_ms,
            seq,
            width: p.width,
            height: p.height,
            frames,
        };
        return msg.to_bytes();
    }
    let mut d = Detector::new(DetectorConfig::default());
    d.set_camera(Some(&scene().camera));
    let (w, h) = (p.width as usize, p.height as usize);
    let on = GrayFrame::packed(&p.on, w, h).unwrap();
    let off = GrayFrame::packed(&p.off, w, h).unwrap();
    let thin = d
        .thin_pair(&on, &off, &retroloc_core::detect::ThinConfig::default())
        .unwrap();
    retroloc_proto::wire::PairMessage::thin(capture_ms, seq, &thin)
        .unwrap()
        .to_bytes()
}

pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

pub fn state() -> AppState {
    let mut config = Config::local(std::env::temp_dir().join("unused"));
    config.admin_token = Some(ADMIN.into());
    config.pool_size = 2;
    AppState::new(config, Arc::new(SqliteStore::in_memory().unwrap()))
}

/// One request through the router (oneshot): status and JSON body (or the
/// text as a JSON string).
pub async fn call(
    state: &AppState,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<String>,
) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(path);
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    let req = req.body(body.map_or_else(Body::empty, Body::from)).unwrap();
    let res = retroloc_server::app(state.clone())
        .oneshot(req)
        .await
        .unwrap();
    let status = res.status();
    let bytes = axum::body::to_bytes(res.into_body(), usize::MAX)
        .await
        .unwrap();
    let text = String::from_utf8_lossy(&bytes).to_string();
    (
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

/// A building with the paper map and a submit and a read token.
pub struct Setup {
    pub submit: String,
    pub read: String,
}

/// The body that creates a token of `role` (without a label).
pub fn create_token(role: Role) -> String {
    to_json(&CreateToken {
        role,
        label: String::new(),
    })
}

pub async fn token(state: &AppState, building: &str, role: Role) -> String {
    let (s, v) = call(
        state,
        "POST",
        &format!("/v1/buildings/{building}/tokens"),
        Some(ADMIN),
        Some(create_token(role)),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    v["token"].as_str().unwrap().to_string()
}

pub async fn setup(state: &AppState) -> Setup {
    let (s, v) = call(
        state,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        Some(to_json(&CreateBuilding {
            id: BUILDING.into(),
            name: "Paper".into(),
        })),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let (s, v) = call(
        state,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(map_json()),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    Setup {
        submit: token(state, BUILDING, Role::Submit).await,
        read: token(state, BUILDING, Role::Read).await,
    }
}

/// A real server on 127.0.0.1:0 over `state`; dropping the sender stops it.
pub struct Server {
    pub addr: SocketAddr,
    pub stop: Option<tokio::sync::oneshot::Sender<()>>,
    pub task: tokio::task::JoinHandle<()>,
}

pub async fn serve(state: &AppState) -> Server {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let state = state.clone();
    let task = tokio::spawn(async move {
        retroloc_server::serve(listener, state, async move {
            let _ = rx.await;
        })
        .await
        .unwrap();
    });
    Server {
        addr,
        stop: Some(tx),
        task,
    }
}

pub type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>;

/// Opens a WebSocket with the token in the protocol list (as a browser).
pub async fn ws(addr: SocketAddr, path: &str, token: &str) -> Ws {
    let mut req = format!("ws://{addr}{path}").into_client_request().unwrap();
    req.headers_mut().insert(
        "sec-websocket-protocol",
        format!("retroloc.v1, bearer.{token}").parse().unwrap(),
    );
    let (ws, res) = tokio_tungstenite::connect_async(req).await.unwrap();
    assert_eq!(res.headers()["sec-websocket-protocol"], "retroloc.v1");
    ws
}

/// Sends a client message.
pub async fn send(ws: &mut Ws, m: &ClientMessage) {
    send_text(ws, m.to_text()).await;
}

/// Sends a text frame as is (for messages the types cannot write).
pub async fn send_text(ws: &mut Ws, text: impl Into<String>) {
    ws.send(Message::Text(text.into().into())).await.unwrap();
}

/// What the server sent next: a JSON message, or the close frame.
#[derive(Debug)]
pub enum Got {
    Json(Value),
    Close(u16, String),
}

pub async fn next(ws: &mut Ws) -> Got {
    loop {
        let m = tokio::time::timeout(std::time::Duration::from_secs(20), ws.next())
            .await
            .expect("no message within 20 s");
        match m {
            Some(Ok(Message::Text(t))) => return Got::Json(serde_json::from_str(&t).unwrap()),
            Some(Ok(Message::Close(Some(f)))) => {
                return Got::Close(u16::from(f.code), f.reason.to_string());
            }
            Some(Ok(Message::Close(None))) | None | Some(Err(_)) => {
                return Got::Close(0, String::new());
            }
            Some(Ok(_)) => {}
        }
    }
}

/// The next JSON message of a type (skipping others, e.g. `map`).
pub async fn next_of(ws: &mut Ws, kind: &str) -> Value {
    loop {
        match next(ws).await {
            Got::Json(v) if v["type"] == kind => return v,
            Got::Json(_) => {}
            Got::Close(c, r) => panic!("closed ({c} {r}) while waiting for {kind}"),
        }
    }
}

/// Waits for the close, skipping messages; returns code and reason.
pub async fn closed(ws: &mut Ws) -> (u16, String, Vec<Value>) {
    let mut seen = Vec::new();
    loop {
        match next(ws).await {
            Got::Json(v) => seen.push(v),
            Got::Close(c, r) => return (c, r, seen),
        }
    }
}

/// A session with hello done.
pub async fn session(addr: SocketAddr, token: &str, user: &str) -> Ws {
    let mut s = ws(addr, "/v1/session", token).await;
    send(&mut s, &hello(user)).await;
    let w = next_of(&mut s, "welcome").await;
    assert_eq!(w["user"], user);
    s
}

/// A plain HTTP/1.1 request to a real server: status and body.
pub async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: &str,
) -> (u16, String) {
    http_with(
        addr,
        method,
        path,
        token,
        "application/json",
        body.as_bytes(),
    )
    .await
}

/// [`http`] with any content type and body bytes.
pub async fn http_with(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    content_type: &str,
    body: &[u8],
) -> (u16, String) {
    http_fallible(addr, method, path, token, content_type, body)
        .await
        .unwrap()
}

/// An admin JSON request that may fail at the socket (a server killed
/// mid-request): the I/O error instead of a panic.
pub async fn http_or_error(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: &str,
) -> std::io::Result<(u16, String)> {
    http_fallible(
        addr,
        method,
        path,
        Some(ADMIN),
        "application/json",
        body.as_bytes(),
    )
    .await
}

async fn http_fallible(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    content_type: &str,
    body: &[u8],
) -> std::io::Result<(u16, String)> {
    let mut s = TcpStream::connect(addr).await?;
    let auth = token
        .map(|t| format!("Authorization: Bearer {t}\r\n"))
        .unwrap_or_default();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).await?;
    s.write_all(body).await?;
    let mut out = Vec::new();
    s.read_to_end(&mut out).await?;
    let text = String::from_utf8_lossy(&out).to_string();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    Ok((status, body))
}

/// Asserts a refusal: its status, and a message that holds `needle`.
#[track_caller]
pub fn refused(got: (StatusCode, Value), status: StatusCode, needle: &str) {
    assert_eq!(got.0, status, "{}", got.1);
    let msg = got.1["message"].as_str().unwrap_or_default();
    assert!(msg.contains(needle), "message {msg:?} lacks {needle:?}");
}

/// Gives [`BUILDING`] the paper scene's camera as its default.
pub async fn put_camera(st: &AppState) {
    let (s, v) = call(
        st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/camera"),
        Some(ADMIN),
        Some(camera_json()),
    )
    .await;
    assert_eq!(s, StatusCode::NO_CONTENT, "{v}");
}
