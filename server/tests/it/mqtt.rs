//! MQTT against a real Mosquitto: a walker across the lobby/hall edge of
//! the two-floor building gives its events on `retroloc/<building>/events`
//! (QoS 1, in order), its last fix retained on its user topic, and Home
//! Assistant's discovery message; the broker killed and started again, the
//! server reconnects by itself and publishes again.

use std::sync::Arc;
use std::time::{Duration, Instant};

use retroloc_server::store::SqliteStore;
use retroloc_server::{AppState, Config};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};
use serde_json::Value;
use tokio::sync::mpsc;

use crate::services::Mosquitto;
use crate::support::ADMIN;
use crate::zones::{two_floor_building, walk_across};

/// A subscriber to `filter` on the broker at `port`: every message it gets,
/// as (topic, JSON or text).
async fn subscribe(port: u16, filter: &str) -> mpsc::UnboundedReceiver<(String, Value)> {
    let mut options = MqttOptions::new(format!("test-{}", rand_id()), "127.0.0.1", port);
    options.set_keep_alive(Duration::from_secs(5));
    options.set_max_packet_size(1 << 20, 1 << 20);
    let (client, mut events) = AsyncClient::new(options, 1024);
    client.subscribe(filter, QoS::AtLeastOnce).await.unwrap();
    let (tx, rx) = mpsc::unbounded_channel();
    let (subscribed_tx, mut subscribed) = mpsc::channel(1);
    tokio::spawn(async move {
        let _client = client;
        loop {
            match events.poll().await {
                Ok(Event::Incoming(Packet::SubAck(_))) => {
                    let _ = subscribed_tx.try_send(());
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    let text = String::from_utf8_lossy(&p.payload).to_string();
                    let v = serde_json::from_str(&text).unwrap_or(Value::String(text));
                    if tx.send((p.topic, v)).is_err() {
                        return;
                    }
                }
                Ok(_) => {}
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
    });
    tokio::time::timeout(Duration::from_secs(10), subscribed.recv())
        .await
        .expect("subscribed within 10 s");
    rx
}

fn rand_id() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Messages of `rx` until `done` says so (at most 10 s).
async fn until(
    rx: &mut mpsc::UnboundedReceiver<(String, Value)>,
    mut done: impl FnMut(&[(String, Value)]) -> bool,
) -> Vec<(String, Value)> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut got = Vec::new();
    while !done(&got) {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, rx.recv()).await {
            Ok(Some(m)) => got.push(m),
            _ => panic!("not all messages within 10 s: {got:?}"),
        }
    }
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fixes_and_events_reach_an_mqtt_broker_and_survive_its_restart() {
    let Some(mut broker) = Mosquitto::start("mqtt::fixes_and_events") else {
        return;
    };
    let mut config = Config::local(std::env::temp_dir().join("unused"));
    config.admin_token = Some(ADMIN.into());
    config.pool_size = 2;
    config.mqtt_url = Some(broker.url());
    config.mqtt_discovery = true;
    config.validate().unwrap();
    let st = AppState::new(config, Arc::new(SqliteStore::in_memory().unwrap()));
    let (submit, _read) = two_floor_building(&st).await;
    let mut events = subscribe(broker.port(), "retroloc/two-floor/events").await;
    let mut discovery = subscribe(broker.port(), "homeassistant/#").await;
    let mut live_fixes = subscribe(broker.port(), "retroloc/two-floor/users/+/fix").await;
    // The server's client connects in the background.
    let hub = st.hub("two-floor").await.unwrap();
    let mqtt = hub.mqtt.clone().expect("the hub publishes to MQTT");
    let deadline = Instant::now() + Duration::from_secs(10);
    while !mqtt.is_connected() {
        assert!(Instant::now() < deadline, "connected within 10 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    let last = walk_across(&st, &submit, "walker", 0).await.last_capture_ms;
    let got = until(&mut events, |g| g.len() >= 6).await;
    let kinds: Vec<String> = got
        .iter()
        .map(|(_, v)| {
            let zone = v["zone"]["id"]
                .as_str()
                .map_or(String::new(), |z| format!(" {z}"));
            format!("{}{zone}", v["type"].as_str().unwrap())
        })
        .collect();
    assert_eq!(
        kinds,
        [
            "floor_change",
            "zone_enter lobby",
            "zone_exit lobby",
            "zone_enter hall",
            "zone_exit hall",
            "zone_enter lobby",
        ],
        "QoS 1 events in order"
    );
    // Once the broker has the walk's last fix, a subscriber that comes
    // later gets it at once, retained.
    until(&mut live_fixes, |g| {
        g.iter().any(|(_, v)| v["capture_ms"] == last)
    })
    .await;
    let mut fixes = subscribe(broker.port(), "retroloc/two-floor/users/+/fix").await;
    let retained = until(&mut fixes, |g| !g.is_empty()).await;
    assert_eq!(retained[0].0, "retroloc/two-floor/users/walker/fix");
    assert_eq!(
        retained[0].1["capture_ms"], last,
        "the last fix is retained"
    );
    let config = until(&mut discovery, |g| !g.is_empty()).await;
    assert_eq!(
        config[0].0,
        "homeassistant/device_tracker/retroloc_two-floor_walker/config"
    );
    assert_eq!(
        config[0].1["json_attributes_topic"],
        "retroloc/two-floor/users/walker/attributes"
    );

    // The broker goes away and comes back: the server reconnects by itself.
    broker.pause();
    let deadline = Instant::now() + Duration::from_secs(10);
    while mqtt.is_connected() {
        assert!(Instant::now() < deadline, "the loss is seen within 10 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    broker.resume();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !mqtt.is_connected() {
        assert!(Instant::now() < deadline, "reconnected within 20 s");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let last = walk_across(&st, &submit, "walker", 1_000)
        .await
        .last_capture_ms;
    let mut fixes = subscribe(broker.port(), "retroloc/two-floor/users/+/fix").await;
    let after = until(&mut fixes, |g| {
        g.iter().any(|(_, v)| v["capture_ms"] == last)
    })
    .await;
    assert!(!after.is_empty());
}
