//! Attacks a client with a valid token could make, each sent to a real
//! server on 127.0.0.1:0 while a well-behaved wearable ("beside") streams
//! detections at 15 Hz on its own token. Each test checks the answer the
//! attacker gets and that the beside session kept getting every fix,
//! none later than [`BESIDE_MAX`] (a liveness bound: the attacks measured
//! before these limits stalled it for 20 s and more).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use retroloc_proto::CameraFile;
use retroloc_proto::wire::{ClientMessage, Detections, Hello, LocateRequest, Role};
use retroloc_server::{AppState, Config};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

use crate::support::*;

/// The slowest answer the beside session may get during an attack.
const BESIDE_MAX: Duration = Duration::from_secs(2);

fn state_with(configure: impl FnOnce(&mut Config)) -> AppState {
    let mut config = Config::local(std::env::temp_dir().join("unused"));
    config.admin_token = Some(ADMIN.into());
    config.pool_size = 2;
    configure(&mut config);
    AppState::new(
        config,
        Arc::new(retroloc_server::store::SqliteStore::in_memory().unwrap()),
    )
}

/// A well-behaved wearable streaming detections at 15 Hz until stopped.
struct Beside {
    stop: Arc<AtomicBool>,
    task: tokio::task::JoinHandle<Vec<Duration>>,
}

impl Beside {
    async fn start(addr: std::net::SocketAddr, st: &AppState) -> Beside {
        let token = token(st, BUILDING, Role::Submit).await;
        let detections: Vec<_> = (0..4).map(|i| detect(&pair(i))).collect();
        let mut s = session(addr, &token, "beside").await;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let task = tokio::spawn(async move {
            let mut took = Vec::new();
            let mut tick = tokio::time::interval(Duration::from_millis(67));
            let mut seq = 0u64;
            while !flag.load(Ordering::SeqCst) {
                tick.tick().await;
                let i = (seq % 4) as usize;
                let sent = Instant::now();
                let m = ClientMessage::Detections(Detections {
                    seq: Some(seq),
                    capture_ms: None,
                    detections: detections[i].clone(),
                });
                send(&mut s, &m).await;
                let fix = next_of(&mut s, "fix").await;
                assert_eq!(fix["seq"], seq, "{fix}");
                assert!(fix["position_m"].is_array(), "no position: {fix}");
                took.push(sent.elapsed());
                seq += 1;
            }
            took
        });
        // A few answers before the attack, so the session is under way.
        tokio::time::sleep(Duration::from_millis(300)).await;
        Beside { stop, task }
    }

    /// Stops the session and checks it kept its pace through the attack.
    async fn check(self) {
        self.stop.store(true, Ordering::SeqCst);
        let took = self.task.await.expect("the beside session failed");
        assert!(took.len() >= 4, "only {} answers", took.len());
        let worst = took.iter().max().copied().unwrap_or_default();
        assert!(
            worst < BESIDE_MAX,
            "the beside session waited {worst:?} for a fix ({} answers)",
            took.len()
        );
    }
}

/// A multipart form of a frame pair with a camera field.
fn pair_form(on: &[u8], off: &[u8], camera: &str) -> (String, Vec<u8>) {
    let boundary = "retroloc-boundary-7f3a";
    let mut body = Vec::new();
    for (name, file, data) in [("on", true, on), ("off", true, off)] {
        let disposition = if file {
            format!("form-data; name=\"{name}\"; filename=\"{name}.png\"")
        } else {
            format!("form-data; name=\"{name}\"")
        };
        body.extend_from_slice(
            format!("--{boundary}\r\nContent-Disposition: {disposition}\r\nContent-Type: image/png\r\n\r\n").as_bytes(),
        );
        body.extend_from_slice(data);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(
        format!("--{boundary}\r\nContent-Disposition: form-data; name=\"camera\"\r\n\r\n{camera}\r\n--{boundary}--\r\n").as_bytes(),
    );
    (format!("multipart/form-data; boundary={boundary}"), body)
}

fn png(width: u32, height: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::GrayImage::new(width, height)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

fn message_of(body: &str) -> String {
    serde_json::from_str::<Value>(body)
        .ok()
        .and_then(|v| v["message"].as_str().map(str::to_string))
        .unwrap_or_else(|| body.to_string())
}

#[tokio::test]
async fn deep_and_long_yaml_cameras_are_refused_without_harm() {
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let beside = Beside::start(srv.addr, &st).await;
    let frame = png(640, 480);
    let path = format!("/v1/buildings/{BUILDING}/locate/pair");
    // 10,000 nested `[`: this overflowed the stack and aborted the process.
    let deep = format!("%YAML:1.0\ncamera_matrix: {}", "[".repeat(10_000));
    let (ct, body) = pair_form(&frame, &frame, &deep);
    let (status, text) = http_with(srv.addr, "POST", &path, Some(&a.submit), &ct, &body).await;
    assert_eq!(status, 422, "{text}");
    assert!(
        message_of(&text).starts_with("form.camera: line 2: "),
        "{text}"
    );
    let (status, text) = http_with(
        srv.addr,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/camera"),
        Some(ADMIN),
        "application/x-yaml",
        deep.as_bytes(),
    )
    .await;
    assert_eq!(status, 422, "{text}");
    // 100,000 lines (800 KB) took 22 s on the async threads; twice at once.
    let long = format!(
        "%YAML:1.0\nimage_width: 640\ncamera_matrix: [\n{} 0 ]\n",
        "   1.0,\n".repeat(100_000)
    );
    let (ct, body) = pair_form(&frame, &frame, &long);
    let (one, two) = tokio::join!(
        http_with(srv.addr, "POST", &path, Some(&a.submit), &ct, &body),
        http_with(srv.addr, "POST", &path, Some(&a.submit), &ct, &body)
    );
    for (status, text) in [one, two] {
        assert_eq!(status, 422, "{text}");
        assert!(
            message_of(&text).contains("at most 262144 are read"),
            "{text}"
        );
    }
    beside.check().await;
}

#[tokio::test]
async fn frames_and_cameras_over_the_limits_are_refused_before_decoding() {
    let st = state();
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let beside = Beside::start(srv.addr, &st).await;
    // A session that declares a 16000 x 16000 camera is refused at hello.
    let mut s = ws(srv.addr, "/v1/session", &a.submit).await;
    let huge = CameraFile {
        width: 16000,
        height: 16000,
        fx: 9000.0,
        fy: 9000.0,
        cx: 8000.0,
        cy: 8000.0,
        dist: None,
        gamma: None,
    };
    let hello = ClientMessage::Hello(Hello {
        building: BUILDING.into(),
        user: "bomb".into(),
        camera: Some(huge),
        record: false,
    });
    send(&mut s, &hello).await;
    let (code, reason, _) = closed(&mut s).await;
    assert_eq!(code, 1007, "{reason}");
    assert!(
        reason.starts_with("hello.camera: a 16000x16000 frame is over"),
        "{reason}"
    );
    // A 16000 x 16000 PNG pair sent for a 640 x 480 camera: refused from
    // its header (it was decoded in full first: +250 MiB, 0.5 s).
    let bomb = png(16000, 16000);
    let camera = camera_json();
    let (ct, body) = pair_form(&bomb, &bomb, &camera);
    let (status, text) = http_with(
        srv.addr,
        "POST",
        &format!("/v1/buildings/{BUILDING}/locate/pair"),
        Some(&a.submit),
        &ct,
        &body,
    )
    .await;
    assert_eq!(status, 422, "{text}");
    assert_eq!(
        message_of(&text),
        "pair: LED-on frame is 16000x16000 but 640x480 was expected"
    );
    // Camera files no camera has.
    for (w, h) in [(4_000_000_000u32, 1u32), (65535, 65535)] {
        let camera = CameraFile {
            width: w,
            height: h,
            fx: 500.0,
            fy: 500.0,
            cx: 100.0,
            cy: 100.0,
            dist: None,
            gamma: None,
        };
        let (status, text) = http(
            srv.addr,
            "PUT",
            &format!("/v1/buildings/{BUILDING}/camera"),
            Some(ADMIN),
            &to_json(&camera),
        )
        .await;
        assert_eq!(status, 422, "{w}x{h}: {text}");
        assert!(
            message_of(&text).contains("over this server's limits"),
            "{text}"
        );
    }
    beside.check().await;
}

#[tokio::test]
async fn shutdown_ends_while_an_sse_client_reads_nothing() {
    let st = state();
    let a = setup(&st).await;
    let mut srv = serve(&st).await;
    // An SSE subscriber with a tiny receive buffer that never reads.
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let mut slow = socket.connect(srv.addr).await.unwrap();
    slow.write_all(
        format!(
            "GET /v1/buildings/{BUILDING}/events?token={} HTTP/1.1\r\nHost: x\r\n\r\n",
            a.read
        )
        .as_bytes(),
    )
    .await
    .unwrap();
    let hub = st.hub(BUILDING).await.unwrap();
    while hub.feed.receiver_count() == 0 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Enough events to fill both sockets' buffers.
    let fix = Arc::new(retroloc_proto::wire::FixOut::without_fix(
        BUILDING,
        1,
        Some(0),
        0,
    ));
    for _ in 0..20_000 {
        hub.publish(Arc::clone(&fix));
        tokio::task::yield_now().await;
    }
    let _ = srv.stop.take().unwrap().send(());
    let stopped = tokio::time::timeout(Duration::from_secs(20), &mut srv.task).await;
    assert!(
        stopped.is_ok(),
        "the server was still running 20 s after the shutdown began"
    );
    drop(slow);
}

#[tokio::test]
async fn a_revoked_token_closes_its_open_session_feed_and_events() {
    let st = state();
    let _a = setup(&st).await;
    let srv = serve(&st).await;
    let beside = Beside::start(srv.addr, &st).await;
    let created = |role: Role| {
        let st = st.clone();
        async move {
            let (_, v) = call(
                &st,
                "POST",
                &format!("/v1/buildings/{BUILDING}/tokens"),
                Some(ADMIN),
                Some(create_token(role)),
            )
            .await;
            (
                v["id"].as_str().unwrap().to_string(),
                v["token"].as_str().unwrap().to_string(),
            )
        }
    };
    let (submit_id, submit) = created(Role::Submit).await;
    let (read_id, read) = created(Role::Read).await;
    let mut s = session(srv.addr, &submit, "mallory").await;
    let mut feed = ws(srv.addr, &format!("/v1/buildings/{BUILDING}/feed"), &read).await;
    let mut events = TcpStream::connect(srv.addr).await.unwrap();
    events
        .write_all(
            format!("GET /v1/buildings/{BUILDING}/events?token={read} HTTP/1.1\r\nHost: x\r\n\r\n")
                .as_bytes(),
        )
        .await
        .unwrap();
    // The stream is open (its head is read) before the revocation.
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        events.read_exact(&mut byte).await.unwrap();
        head.push(byte[0]);
    }
    assert!(
        head.starts_with(b"HTTP/1.1 200"),
        "{}",
        String::from_utf8_lossy(&head)
    );
    for id in [&submit_id, &read_id] {
        let (status, _) = call(
            &st,
            "DELETE",
            &format!("/v1/buildings/{BUILDING}/tokens/{id}"),
            Some(ADMIN),
            None,
        )
        .await;
        assert_eq!(status, axum::http::StatusCode::NO_CONTENT);
    }
    let (code, reason, _) = closed(&mut s).await;
    assert_eq!((code, reason.as_str()), (1008, "token revoked"));
    let (code, reason, _) = closed(&mut feed).await;
    assert_eq!((code, reason.as_str()), (1008, "token revoked"));
    // The SSE response ends (chunked: its last chunk) instead of
    // streaming on.
    let mut seen = Vec::new();
    let ended = tokio::time::timeout(Duration::from_secs(5), async {
        let mut buf = [0u8; 4096];
        loop {
            match events.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(n) => {
                    seen.extend_from_slice(&buf[..n]);
                    if seen.ends_with(b"0\r\n\r\n") {
                        return;
                    }
                }
            }
        }
    })
    .await;
    assert!(ended.is_ok(), "the SSE stream went on after revocation");
    beside.check().await;
}

#[tokio::test]
async fn pings_do_not_extend_the_hello_deadline_and_connections_per_token_are_capped() {
    let st = state_with(|c| {
        c.hello_timeout_ms = 1000;
        c.max_connections_per_token = 3;
    });
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let beside = Beside::start(srv.addr, &st).await;
    // A connection that pings every 200 ms and never says hello.
    let started = Instant::now();
    let mut idle = ws(srv.addr, "/v1/session", &a.read).await;
    let closed_at = loop {
        tokio::select! {
            m = idle.next() => match m {
                Some(Ok(Message::Close(Some(f)))) => {
                    assert_eq!(u16::from(f.code), 1008);
                    assert_eq!(f.reason.as_str(), "no hello within 1000 ms");
                    break started.elapsed();
                }
                Some(Ok(_)) => {}
                other => panic!("no close frame: {other:?}"),
            },
            () = tokio::time::sleep(Duration::from_millis(200)) => {
                idle.send(Message::Ping(vec![1].into())).await.unwrap();
            }
        }
    };
    assert!(closed_at < Duration::from_secs(5), "{closed_at:?}");
    // Its place comes back once the server lets go of the socket.
    drop(idle);
    tokio::time::sleep(retroloc_server::wsio::LINGER + Duration::from_millis(500)).await;
    // Three open on one token; the fourth is refused until one closes.
    let mut open = Vec::new();
    for _ in 0..3 {
        open.push(ws(srv.addr, "/v1/session", &a.read).await);
    }
    let (status, text) = http(srv.addr, "GET", "/v1/session", Some(&a.read), "").await;
    assert_eq!(status, 429, "{text}");
    assert!(message_of(&text).contains("3 connections open"), "{text}");
    let mut first = open.remove(0);
    first.close(None).await.unwrap();
    drop(first);
    let mut again = None;
    for _ in 0..50 {
        let (status, _) = http(srv.addr, "GET", "/v1/session", Some(&a.read), "").await;
        // 400: a plain GET is not an upgrade, but the token had room.
        if status == 400 {
            again = Some(status);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(again, Some(400), "the closed connection's place came back");
    beside.check().await;
}

#[tokio::test]
async fn http_requests_per_token_are_rate_limited() {
    let st = state_with(|c| c.max_requests_per_s = 5.0);
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let beside = Beside::start(srv.addr, &st).await;
    let path = format!("/v1/buildings/{BUILDING}/fixes");
    let mut statuses = Vec::new();
    for _ in 0..80 {
        statuses.push(http(srv.addr, "GET", &path, Some(&a.read), "").await.0);
    }
    let limited = statuses.iter().filter(|&&s| s == 429).count();
    assert!(
        statuses.iter().all(|&s| s == 200 || s == 429),
        "{statuses:?}"
    );
    // A burst of 10 passes, then about 5 a second (so even a host that
    // takes seconds over the 80 requests sees most of them refused).
    assert!(limited >= 20, "{limited} of 80 refused: {statuses:?}");
    let (status, text) = http(srv.addr, "GET", &path, Some(&a.read), "").await;
    if status == 429 {
        assert!(
            message_of(&text).contains("5 requests per second"),
            "{text}"
        );
    }
    // The admin is not limited.
    for _ in 0..50 {
        assert_eq!(http(srv.addr, "GET", &path, Some(ADMIN), "").await.0, 200);
    }
    beside.check().await;
}

#[tokio::test]
async fn user_ids_are_bounded_and_the_fix_table_forgets_the_oldest() {
    let st = state_with(|c| {
        c.max_users_per_building = 50;
        c.max_requests_per_s = 0.0;
    });
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let beside = Beside::start(srv.addr, &st).await;
    let detections = detect(&pair(0));
    let path = format!("/v1/buildings/{BUILDING}/locate");
    let body = to_json(&LocateRequest {
        camera: Some(camera()),
        detections: detections.clone(),
        capture_ms: None,
        user: Some("x".repeat(4 << 20)),
    });
    let (status, text) = http(srv.addr, "POST", &path, Some(&a.submit), &body).await;
    assert_eq!(status, 400, "{}", &text[..text.len().min(200)]);
    assert_eq!(
        message_of(&text),
        "body.user: must be 1 to 128 bytes, not 4194304"
    );
    let (status, text) = http(
        srv.addr,
        "POST",
        &format!(
            "/v1/buildings/{BUILDING}/locate/pair?user={}",
            "y".repeat(200)
        ),
        Some(&a.submit),
        "",
    )
    .await;
    assert_eq!(status, 400, "{text}");
    assert!(
        message_of(&text).starts_with("query.user: must be 1 to 128"),
        "{text}"
    );
    // 200 distinct users through a table of 50.
    for i in 0..200 {
        let body = to_json(&LocateRequest {
            camera: Some(camera()),
            detections: detections.clone(),
            capture_ms: None,
            user: Some(format!("u{i}")),
        });
        let (status, text) = http(srv.addr, "POST", &path, Some(&a.submit), &body).await;
        assert_eq!(status, 200, "{text}");
    }
    let (status, text) = http(
        srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&a.read),
        "",
    )
    .await;
    assert_eq!(status, 200);
    let all: Value = serde_json::from_str(&text).unwrap();
    let users: Vec<&str> = all["fixes"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|f| f["user"].as_str())
        .collect();
    assert!(users.len() <= 50, "{} users kept", users.len());
    assert!(users.contains(&"u199"), "the newest user was forgotten");
    assert!(!users.contains(&"u0"), "the oldest user was kept");
    beside.check().await;
}

#[tokio::test]
async fn fixes_older_than_the_ttl_are_forgotten() {
    let st = state_with(|c| c.user_ttl_s = 2);
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let body = to_json(&LocateRequest {
        camera: Some(camera()),
        detections: detect(&pair(0)),
        capture_ms: None,
        user: Some("brief".into()),
    });
    let path = format!("/v1/buildings/{BUILDING}/locate");
    let (status, text) = http(srv.addr, "POST", &path, Some(&a.submit), &body).await;
    assert_eq!(status, 200, "{text}");
    let one = format!("/v1/buildings/{BUILDING}/fixes/brief");
    assert_eq!(http(srv.addr, "GET", &one, Some(&a.read), "").await.0, 200);
    tokio::time::sleep(Duration::from_millis(4100)).await;
    assert_eq!(http(srv.addr, "GET", &one, Some(&a.read), "").await.0, 404);
    let (_, text) = http(
        srv.addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/fixes"),
        Some(&a.read),
        "",
    )
    .await;
    assert!(!text.contains("brief"), "{text}");
}

/// A client frame: FIN, `opcode`, masked unless `unmasked`.
fn frame(opcode: u8, payload: &[u8], unmasked: bool) -> Vec<u8> {
    let mut f = vec![0x80 | opcode];
    let mask_bit = if unmasked { 0 } else { 0x80 };
    match payload.len() {
        n if n < 126 => f.push(mask_bit | n as u8),
        n if n <= 0xffff => {
            f.push(mask_bit | 126);
            f.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            f.push(mask_bit | 127);
            f.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
    if unmasked {
        f.extend_from_slice(payload);
    } else {
        let key = [0x12u8, 0x34, 0x56, 0x78];
        f.extend_from_slice(&key);
        f.extend(payload.iter().enumerate().map(|(i, b)| b ^ key[i % 4]));
    }
    f
}

/// A WebSocket opened by hand (so that frames can break the rules).
async fn raw_ws(addr: std::net::SocketAddr, token: &str) -> TcpStream {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let req = format!(
        "GET /v1/session HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\nAuthorization: Bearer {token}\r\n\r\n"
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        s.read_exact(&mut byte).await.unwrap();
        head.push(byte[0]);
    }
    assert!(
        head.starts_with(b"HTTP/1.1 101"),
        "{}",
        String::from_utf8_lossy(&head)
    );
    s
}

/// Reads server frames until a close frame: its code, or `None` if the
/// connection ended without one.
async fn close_code(s: &mut TcpStream) -> Option<u16> {
    let read = async {
        loop {
            let mut h = [0u8; 2];
            if let Err(e) = s.read_exact(&mut h).await {
                eprintln!("read: {e}");
                return None;
            }
            let mut len = u64::from(h[1] & 0x7f);
            if len == 126 {
                let mut b = [0u8; 2];
                s.read_exact(&mut b).await.ok()?;
                len = u64::from(u16::from_be_bytes(b));
            } else if len == 127 {
                let mut b = [0u8; 8];
                s.read_exact(&mut b).await.ok()?;
                len = u64::from_be_bytes(b);
            }
            let mut payload = vec![0u8; len as usize];
            s.read_exact(&mut payload).await.ok()?;
            if h[0] & 0x0f == 0x8 {
                return payload.get(..2).map(|c| u16::from_be_bytes([c[0], c[1]]));
            }
        }
    };
    tokio::time::timeout(Duration::from_secs(10), read)
        .await
        .ok()
        .flatten()
}

#[tokio::test]
async fn protocol_violations_get_a_close_frame_with_their_code() {
    let st = state_with(|c| c.max_message_bytes = 64 << 10);
    let a = setup(&st).await;
    let srv = serve(&st).await;
    let beside = Beside::start(srv.addr, &st).await;
    let hello = hello("raw").to_text();
    let cases: [(&str, Vec<u8>, u16); 4] = [
        (
            "invalid UTF-8",
            frame(0x1, b"{\"type\": \"\xff\xfe\"}", false),
            1007,
        ),
        ("unmasked frame", frame(0x2, b"abc", true), 1002),
        ("reserved opcode", frame(0x3, b"abc", false), 1002),
        (
            "oversized message",
            frame(0x2, &vec![0u8; 100 << 10], false),
            1009,
        ),
    ];
    for (what, bad, expected) in cases {
        let mut s = raw_ws(srv.addr, &a.submit).await;
        s.write_all(&frame(0x1, hello.as_bytes(), false))
            .await
            .unwrap();
        s.write_all(&bad).await.unwrap();
        assert_eq!(close_code(&mut s).await, Some(expected), "{what}");
    }
    // Before the hello, too.
    let mut s = raw_ws(srv.addr, &a.submit).await;
    s.write_all(&frame(0x3, b"x", false)).await.unwrap();
    assert_eq!(
        close_code(&mut s).await,
        Some(1002),
        "reserved opcode first"
    );
    // Text that is not JSON is named as such.
    let mut s = ws(srv.addr, "/v1/session", &a.submit).await;
    s.send(Message::Text("not json".into())).await.unwrap();
    let Got::Json(e) = next(&mut s).await else {
        panic!("no error message")
    };
    assert!(
        e["message"]
            .as_str()
            .unwrap()
            .starts_with("message: not JSON: "),
        "{e}"
    );
    beside.check().await;
}

#[tokio::test]
async fn absurd_maps_are_refused_with_the_place() {
    let st = state();
    let _a = setup(&st).await;
    let mut map: Value = serde_json::from_str(&map_json()).unwrap();
    map["floors"][0]["markers"][0]["position_m"][0] = json!(1e300);
    let (status, v) = call(
        &st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(map.to_string()),
    )
    .await;
    assert_eq!(status, 422, "{v}");
    assert!(
        v["message"]
            .as_str()
            .unwrap()
            .contains("floors[0].markers[0].position_m: must be within 100000 m"),
        "{v}"
    );
    let mut map: Value = serde_json::from_str(&map_json()).unwrap();
    map["floors"][0]["elevation_m"] = json!(1e308);
    let (status, v) = call(
        &st,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        Some(map.to_string()),
    )
    .await;
    assert_eq!(status, 422, "{v}");
}

/// A `tracing` writer into a shared buffer.
#[derive(Clone, Default)]
struct Captured(Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for Captured {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[tokio::test(flavor = "current_thread")]
async fn a_token_in_the_query_is_never_logged() {
    let st = state();
    let a = setup(&st).await;
    let out = Captured::default();
    let writer = out.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_max_level(tracing::Level::TRACE)
        .with_writer(move || writer.clone())
        .finish();
    let _default = tracing::subscriber::set_default(subscriber);
    let fixes = format!("/v1/buildings/{BUILDING}/fixes?token={}", a.read);
    // `tracing` caches each callsite's interest for the whole process,
    // from the subscriber of the thread that reaches it first: the other
    // tests of this binary run on threads without one, and may cache
    // "never" for the request's span. A first request registers every
    // callsite of the path, the rebuild then takes this thread's
    // subscriber for all of them, and the second request is the one
    // checked.
    call(&st, "GET", &fixes, None, None).await;
    tracing::callsite::rebuild_interest_cache();
    out.0.lock().unwrap().clear();
    let (status, _) = call(&st, "GET", &fixes, None, None).await;
    assert_eq!(status, axum::http::StatusCode::OK);
    let logged = String::from_utf8_lossy(&out.0.lock().unwrap()).to_string();
    assert!(
        logged.contains("/fixes"),
        "the request was not logged: {logged}"
    );
    assert!(!logged.contains(&a.read), "the token was logged: {logged}");
}
