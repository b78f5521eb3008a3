//! The wearable's session (`retroloc_client::stream::session`) against a
//! real server in-process: what it retries, what it takes as a refusal,
//! and how it paces itself under the server's announced limit.

use std::time::{Duration, Instant};

use retroloc_client::stream::session::run;
use retroloc_client::stream::{
    Outbox, Outgoing, OutgoingMessage, SessionConfig, SessionError, SessionEvent,
};
use retroloc_proto::wire::{ClientMessage, Detections};
use retroloc_tools::demo::LocalServer;
use tokio::sync::mpsc;

fn config(server: &str) -> SessionConfig {
    SessionConfig {
        servers: vec![server.into()],
        token: "t".into(),
        building: "b".into(),
        user: "u".into(),
        camera: None,
        record: false,
    }
}

fn outgoing(seq: u64) -> Outgoing {
    Outgoing {
        seq,
        capture_ms: 0,
        frame_sequence: seq,
        on_sequence: seq,
        message: OutgoingMessage::Text(String::new()),
    }
}

/// Observation `seq`: a detections message without detections.
fn empty_detections(seq: u64) -> Outgoing {
    Outgoing {
        message: OutgoingMessage::Text(
            ClientMessage::Detections(Detections {
                seq: Some(seq),
                capture_ms: None,
                detections: Vec::new(),
            })
            .to_text(),
        ),
        ..outgoing(seq)
    }
}

/// A server that says "too many" (429) is retried, not a refusal.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn too_many_connections_is_retried_with_the_back_off() {
    let scene = retroloc_sim::Scene::builtin("paper").expect("paper");
    let server = LocalServer::start_with("127.0.0.1:0".parse().expect("addr"), &scene, |c| {
        c.max_connections_per_token = 1
    })
    .await
    .expect("server");
    // The token's one connection is taken.
    let url = format!(
        "{}/v1/session?token={}",
        server.ws_url(),
        server.submit_token
    );
    let (_held, _) = tokio_tungstenite::connect_async(url).await.expect("first");
    let mut config = config(&server.http_url());
    config.building = server.building.clone();
    config.token = server.submit_token.clone();
    let outbox = std::sync::Arc::new(Outbox::default());
    let (tx, mut rx) = mpsc::unbounded_channel();
    let closer = std::sync::Arc::clone(&outbox);
    let watcher = tokio::spawn(async move {
        let mut reasons = Vec::new();
        while let Some(event) = rx.recv().await {
            if let SessionEvent::Disconnected { reason, .. } = event {
                reasons.push(reason);
                closer.close();
            }
        }
        reasons
    });
    let summary = run(&config, &outbox, &tx).await.expect("not a refusal");
    drop(tx);
    let reasons = watcher.await.expect("watcher");
    assert_eq!(summary.connections, 0);
    assert!(
        reasons.first().is_some_and(|r| r.contains("429")),
        "{reasons:?}"
    );
}

/// A token the server does not know is a refusal, not a retry.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unknown_token_is_refused_at_once() {
    let scene = retroloc_sim::Scene::builtin("paper").expect("paper");
    let server = LocalServer::start("127.0.0.1:0".parse().expect("addr"), &scene)
        .await
        .expect("server");
    let mut config = config(&server.http_url());
    config.building = server.building.clone();
    config.token = "rlt_not_a_token".into();
    let outbox = Outbox::default();
    let (tx, _rx) = mpsc::unbounded_channel();
    let err = run(&config, &outbox, &tx).await.expect_err("refused");
    assert!(matches!(err, SessionError::Refused(_)), "{err}");
    assert!(err.to_string().contains("401"), "{err}");
    // A read token of the right building is refused too (wrong role).
    config.token = server.read_token.clone();
    outbox.put(outgoing(1));
    let err = run(&config, &outbox, &tx).await.expect_err("refused");
    assert!(err.to_string().contains("submit"), "{err}");
    server.stop().await.expect("stop");
}

/// A producer far faster than the server's limit: the session keeps
/// under the limit the welcome announces and is not closed for it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fast_producer_is_paced_under_the_servers_limit() {
    let scene = retroloc_sim::Scene::builtin("paper").expect("paper");
    let server = LocalServer::start_with("127.0.0.1:0".parse().expect("addr"), &scene, |c| {
        c.max_messages_per_s = 10.0
    })
    .await
    .expect("server");
    let mut config = config(&server.http_url());
    config.building = server.building.clone();
    config.token = server.submit_token.clone();
    let outbox = std::sync::Arc::new(Outbox::default());
    let producer = {
        let outbox = std::sync::Arc::clone(&outbox);
        tokio::spawn(async move {
            let started = Instant::now();
            let mut seq = 0;
            while started.elapsed() < Duration::from_millis(2500) {
                seq += 1;
                outbox.put(empty_detections(seq));
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            outbox.close();
        })
    };
    let (tx, _rx) = mpsc::unbounded_channel();
    let summary = run(&config, &outbox, &tx).await.expect("not refused");
    producer.await.expect("producer");
    server.stop().await.expect("stop");
    // 9 a second for 2.5 s, and the first at once.
    assert!((15..=27).contains(&summary.sent), "{summary:?}");
    assert_eq!(summary.fixes, summary.sent, "{summary:?}");
    // The producer offered many times what was sent (the newest won), at
    // whatever pace a busy host lets a 1 ms sleep run.
    assert!(
        outbox.replaced() > 3 * summary.sent,
        "the producer did not outrun the session: {} replaced, {summary:?}",
        outbox.replaced()
    );
}

/// The last observation put before the outbox closes is sent and
/// answered, however soon the close follows it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_last_observation_before_the_close_is_sent() {
    let scene = retroloc_sim::Scene::builtin("paper").expect("paper");
    let server = LocalServer::start("127.0.0.1:0".parse().expect("addr"), &scene)
        .await
        .expect("server");
    let mut config = config(&server.http_url());
    config.building = server.building.clone();
    config.token = server.submit_token.clone();
    let outbox = std::sync::Arc::new(Outbox::default());
    let (tx, mut rx) = mpsc::unbounded_channel();
    let producer = {
        let outbox = std::sync::Arc::clone(&outbox);
        tokio::spawn(async move {
            for seq in 1..=5u64 {
                // Each after the one before has gone, the last closed at once.
                while !outbox.is_empty() {
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                outbox.put(empty_detections(seq));
            }
            outbox.close();
        })
    };
    let summary = run(&config, &outbox, &tx).await.expect("not refused");
    producer.await.expect("producer");
    drop(tx);
    let mut answered = Vec::new();
    while let Some(e) = rx.recv().await {
        if let SessionEvent::Fix { fix, .. } = e {
            answered.extend(fix.seq);
        }
    }
    server.stop().await.expect("stop");
    assert_eq!((summary.sent, summary.fixes), (5, 5), "{summary:?}");
    assert_eq!(answered, [1, 2, 3, 4, 5]);
    assert_eq!(outbox.replaced(), 0);
}
