//! The real binary: an acknowledged map push survives `kill -9`; SIGTERM
//! closes a live session with a close frame.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};

use retroloc_proto::wire::Role;
use serde_json::Value;

use crate::support::*;

/// Starts the binary on a free port; returns it and its address.
fn start(dir: &std::path::Path) -> (Child, SocketAddr) {
    start_with(dir, &[])
}

/// Starts the binary on a free port with these extra environment
/// variables; returns it and its address once it listens.
pub fn start_with(dir: &std::path::Path, env: &[(&str, &str)]) -> (Child, SocketAddr) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_retroloc-server"))
        .args(["--listen", "127.0.0.1:0", "--data-dir"])
        .arg(dir)
        .envs(env.iter().copied())
        .env("RETROLOC_ADMIN_TOKEN", ADMIN)
        .env("RETROLOC_LOG_FORMAT", "json")
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let line = lines
            .next()
            .expect("server exited before it was ready")
            .unwrap();
        let v: Value = serde_json::from_str(&line).unwrap_or(Value::Null);
        if let Some(listen) = v["fields"]["listen"].as_str() {
            break listen.parse().unwrap();
        }
    };
    // Keep draining the logs so the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (child, addr)
}

#[tokio::test]
async fn push_survives_kill_9_and_sigterm_closes_sessions() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, addr) = start(dir.path());
    let (s, _) = http(
        addr,
        "POST",
        "/v1/buildings",
        Some(ADMIN),
        &create_building(BUILDING),
    )
    .await;
    assert_eq!(s, 201);
    let (s, body) = http(
        addr,
        "PUT",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        &map_json(),
    )
    .await;
    assert_eq!(s, 201, "{body}");
    let (s, body) = http(
        addr,
        "POST",
        &format!("/v1/buildings/{BUILDING}/tokens"),
        Some(ADMIN),
        &create_token(Role::Submit),
    )
    .await;
    assert_eq!(s, 201, "{body}");
    let submit = serde_json::from_str::<Value>(&body).unwrap()["token"]
        .as_str()
        .unwrap()
        .to_string();
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let (mut child, addr) = start(dir.path());
    let (s, body) = http(
        addr,
        "GET",
        &format!("/v1/buildings/{BUILDING}/map"),
        Some(ADMIN),
        "",
    )
    .await;
    assert_eq!(s, 200);
    assert!(body.contains(BUILDING));
    let mut ws = session(addr, &submit, "eve").await;
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let (code, reason, _) = closed(&mut ws).await;
    assert_eq!((code, reason.as_str()), (1001, "server shutting down"));
    assert!(child.wait().unwrap().success());
}
