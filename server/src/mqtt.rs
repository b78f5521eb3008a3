//! Publishing to an MQTT broker (`--mqtt-url mqtt://host:1883`), for the
//! services and home-automation systems that speak MQTT: each fix made on
//! this replica as `<prefix>/<building>/users/<user>/fix` (QoS 0, retained:
//! a new subscriber gets every user's last fix at once), and each zone and
//! floor event as `<prefix>/<building>/events` (QoS 1). With
//! `--mqtt-discovery`, Home Assistant's `device_tracker` discovery messages
//! too. The client (rumqttc) reconnects by itself, with a growing pause;
//! publishing never waits: a full queue (4,096 messages, while the broker
//! is away) drops the message and counts it.

use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use retroloc_proto::wire::{FixOut, ServerMessage};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};

/// Messages waiting for the broker at most.
const QUEUE: usize = 4096;
/// The longest pause between two connection attempts.
const MAX_PAUSE: Duration = Duration::from_secs(8);

/// Why MQTT cannot start.
#[derive(Debug, thiserror::Error)]
#[error("--mqtt-url {url}: {reason}")]
pub struct MqttError {
    url: String,
    reason: String,
}

/// What to publish where.
#[derive(Debug, Clone)]
pub struct MqttSettings {
    /// `mqtt://host[:port]`.
    pub url: String,
    /// The first segment of every topic.
    pub prefix: String,
    /// Home Assistant discovery messages.
    pub discovery: bool,
}

/// The options of `settings`' broker, or the fault of its URL.
pub fn options(settings: &MqttSettings) -> Result<MqttOptions, MqttError> {
    let fail = |reason: String| MqttError {
        url: settings.url.clone(),
        reason,
    };
    let url = reqwest::Url::parse(&settings.url).map_err(|e| fail(e.to_string()))?;
    if url.scheme() != "mqtt" {
        return Err(fail("only mqtt:// URLs are supported".into()));
    }
    let Some(host) = url.host_str().filter(|h| !h.is_empty()) else {
        return Err(fail("no broker host".into()));
    };
    let mut id = [0u8; 6];
    getrandom::fill(&mut id).map_err(|e| fail(format!("no random client ID: {e}")))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let mut options = MqttOptions::new(
        format!("retroloc-{}", hex::encode(id)),
        host,
        url.port().unwrap_or(1883),
    );
    if !url.username().is_empty() {
        options.set_credentials(url.username(), url.password().unwrap_or(""));
    }
    options.set_keep_alive(Duration::from_secs(30));
    options.set_clean_session(true);
    Ok(options)
}

/// A connection to the broker.
pub struct Mqtt {
    client: AsyncClient,
    settings: MqttSettings,
    connected: Arc<AtomicBool>,
    /// Users whose discovery message was sent.
    announced: Mutex<HashSet<(String, String)>>,
}

impl std::fmt::Debug for Mqtt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mqtt")
            .field("url", &self.settings.url)
            .field("connected", &self.connected.load(Ordering::Relaxed))
            .finish()
    }
}

impl Mqtt {
    /// Connects (in the background: the broker may come later) and keeps
    /// connecting until the process ends.
    pub fn start(settings: MqttSettings) -> Result<Arc<Mqtt>, MqttError> {
        let (client, mut events) = AsyncClient::new(options(&settings)?, QUEUE);
        let connected = Arc::new(AtomicBool::new(false));
        let mqtt = Arc::new(Mqtt {
            client,
            settings,
            connected: Arc::clone(&connected),
            announced: Mutex::new(HashSet::new()),
        });
        let url = mqtt.settings.url.clone();
        tokio::spawn(async move {
            let mut pause = Duration::from_millis(250);
            loop {
                match events.poll().await {
                    Ok(Event::Incoming(Packet::ConnAck(_))) => {
                        connected.store(true, Ordering::Relaxed);
                        crate::metrics::global().mqtt_connected(true);
                        pause = Duration::from_millis(250);
                        tracing::info!(%url, "mqtt connected");
                    }
                    Ok(_) => {}
                    Err(e) => {
                        if connected.swap(false, Ordering::Relaxed) {
                            tracing::warn!(%url, error = %e, "mqtt connection lost");
                        }
                        crate::metrics::global().mqtt_connected(false);
                        tokio::time::sleep(pause).await;
                        pause = (pause * 2).min(MAX_PAUSE);
                    }
                }
            }
        });
        Ok(mqtt)
    }

    /// Whether the broker is connected now.
    pub fn is_connected(&self) -> bool {
        self.connected.load(Ordering::Relaxed)
    }

    /// Publishes a fix made here and the events it made.
    pub fn offer(&self, fix: &FixOut, events: &[ServerMessage]) {
        let Some(user) = fix.user.as_deref() else {
            return;
        };
        let base = format!(
            "{}/{}/users/{}",
            self.settings.prefix,
            fix.building,
            topic_segment(user)
        );
        self.send(format!("{base}/fix"), QoS::AtMostOnce, true, fix.to_json());
        if self.settings.discovery {
            self.announce(&fix.building, user, &base);
            self.send(
                format!("{base}/state"),
                QoS::AtMostOnce,
                true,
                state_of(fix),
            );
            self.send(
                format!("{base}/attributes"),
                QoS::AtMostOnce,
                true,
                attributes_of(fix),
            );
        }
        for event in events {
            let topic = format!("{}/{}/events", self.settings.prefix, fix.building);
            self.send(topic, QoS::AtLeastOnce, false, event.to_text());
        }
    }

    /// Home Assistant's discovery message of a user, once per process.
    fn announce(&self, building: &str, user: &str, base: &str) {
        let first = self
            .announced
            .lock()
            .is_ok_and(|mut a| a.insert((building.to_string(), user.to_string())));
        if !first {
            return;
        }
        let id = format!("retroloc_{building}_{}", slug(user));
        let config = serde_json::json!({
            "name": user,
            "unique_id": id,
            "object_id": id,
            "state_topic": format!("{base}/state"),
            "json_attributes_topic": format!("{base}/attributes"),
            "source_type": "gps",
            "device": {"identifiers": [id], "name": user, "manufacturer": "retroloc"},
        });
        self.send(
            format!("homeassistant/device_tracker/{id}/config"),
            QoS::AtLeastOnce,
            true,
            config.to_string(),
        );
    }

    fn send(&self, topic: String, qos: QoS, retain: bool, payload: String) {
        let metrics = crate::metrics::global();
        match self.client.try_publish(topic, qos, retain, payload) {
            Ok(()) => metrics.mqtt_message(true),
            Err(_) => metrics.mqtt_message(false),
        }
    }
}

/// A user ID as one topic level: `/`, `+`, `#`, `%` and control characters
/// percent-encoded, so that no ID can reach another's topic or a wildcard.
pub fn topic_segment(user: &str) -> String {
    let mut out = String::with_capacity(user.len());
    for c in user.chars() {
        if matches!(c, '/' | '+' | '#' | '%') || c.is_control() {
            let mut buf = [0u8; 4];
            for b in c.encode_utf8(&mut buf).bytes() {
                out.push_str(&format!("%{b:02X}"));
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// An ID for Home Assistant: letters, digits and `_` only.
fn slug(user: &str) -> String {
    user.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// A device tracker's state: the first zone's name, else the floor's, else
/// `not_home`.
fn state_of(fix: &FixOut) -> String {
    fix.zones
        .first()
        .map(|z| {
            if z.name.is_empty() {
                z.id.clone()
            } else {
                z.name.clone()
            }
        })
        .or_else(|| fix.floor.as_ref().map(|f| f.id.clone()))
        .unwrap_or_else(|| "not_home".into())
}

/// A device tracker's attributes: the position on the Earth when the map
/// is anchored (`latitude`, `longitude`, `gps_accuracy`), and in the floor.
fn attributes_of(fix: &FixOut) -> String {
    let mut a = serde_json::json!({
        "floor": fix.floor.as_ref().map(|f| f.id.clone()),
        "position_m": fix.position_m,
        "zones": fix.zones.iter().map(|z| z.id.clone()).collect::<Vec<_>>(),
    });
    if let Some(c) = &fix.coords {
        a["latitude"] = c.latitude.into();
        a["longitude"] = c.longitude.into();
        a["gps_accuracy"] = c.accuracy.into();
    }
    a.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn user_ids_cannot_reach_other_topics_or_wildcards() {
        assert_eq!(topic_segment("alice"), "alice");
        assert_eq!(topic_segment("a/b+c#d%e"), "a%2Fb%2Bc%23d%25e");
        assert_eq!(topic_segment("x\u{0}y"), "x%00y");
        assert_eq!(slug("Bob Smith-2"), "bob_smith_2");
    }

    #[test]
    fn only_mqtt_urls_are_taken() {
        let s = |url: &str| MqttSettings {
            url: url.into(),
            prefix: "retroloc".into(),
            discovery: false,
        };
        assert!(options(&s("mqtt://127.0.0.1:1883")).is_ok());
        let e = options(&s("http://broker")).unwrap_err().to_string();
        assert!(e.contains("mqtt://"), "{e}");
        assert!(options(&s("mqtt://")).is_err());
    }
}
