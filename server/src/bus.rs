//! The NATS connection that joins the replicas: what one replica does that
//! the others must know travels on these subjects (prefix `retroloc.v1`):
//!
//! | subject | payload | sent when |
//! |---|---|---|
//! | `retroloc.v1.fix.<building>` | a JSON array of fixes (as on the feed) | a replica makes fixes |
//! | `retroloc.v1.current.<building>` | request; answers are arrays of fixes | a replica loads a building and asks the others for its current fixes |
//! | `retroloc.v1.seen.<building>` | request; answers are a `SeenReport` (JSON, `proto::wire::replica`) | a replica loads a building and asks the others what markers its fixes used ([`crate::seen`]) |
//! | `retroloc.v1.ctl` | a [`Control`] (JSON, `proto::wire::replica`) | a map is pushed, a camera set, a building deleted, a token revoked, a webhook created or deleted |
//!
//! The connection is opened with `no_echo`: a replica never receives what
//! it published itself. Publishing never waits: messages go through a
//! bounded queue to one task that writes them to NATS; when NATS is away
//! and the queue is full, fixes are dropped (counted in
//! `retroloc_bus_dropped_total`) and the sessions go on. The writer sends
//! the fixes that arrive within [`LINGER`] of each other together, one
//! message per building (at most [`FIXES_PER_MESSAGE`]): under load NATS
//! carries one message for many fixes, for 2 ms more on the way.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use axum::body::Bytes;
pub use retroloc_proto::wire::Control;
use retroloc_proto::wire::FixOut;
use tokio::sync::{Notify, mpsc};

/// Messages waiting for the NATS writer at most.
const QUEUE: usize = 16_384;

/// Fixes one NATS message carries at most (a few hundred kB, under NATS's
/// default 1 MB limit).
pub const FIXES_PER_MESSAGE: usize = 256;

/// How long the writer waits after a message for others to send with it.
pub const LINGER: std::time::Duration = std::time::Duration::from_millis(2);

/// What waits for the NATS writer.
enum Outgoing {
    /// A fix of a building, batched with the others waiting.
    Fix(String, Arc<FixOut>),
    /// A message as is.
    Raw(String, Bytes),
}

/// The control subject.
pub const CONTROL_SUBJECT: &str = "retroloc.v1.ctl";

/// The subject of a building's fixes.
pub fn fix_subject(building: &str) -> String {
    format!("retroloc.v1.fix.{building}")
}

/// The subject on which a building's current fixes are asked for.
pub fn current_subject(building: &str) -> String {
    format!("retroloc.v1.current.{building}")
}

/// The subject on which a building's counts of the markers its fixes used
/// are asked for.
pub fn seen_subject(building: &str) -> String {
    format!("retroloc.v1.seen.{building}")
}

/// A failure to reach NATS.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The URL or the server refused the connection.
    #[error("nats: cannot connect to {url}: {reason}")]
    Connect {
        /// The URL given.
        url: String,
        /// What went wrong.
        reason: String,
    },
    /// A subscription failed.
    #[error("nats: cannot subscribe to {subject}: {reason}")]
    Subscribe {
        /// The subject.
        subject: String,
        /// What went wrong.
        reason: String,
    },
}

/// The replicas' NATS connection (cheap to clone).
#[derive(Clone)]
pub struct Bus {
    client: async_nats::Client,
    outgoing: mpsc::Sender<Outgoing>,
    connected: Arc<AtomicBool>,
    reconnected: Arc<Notify>,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("connected", &self.is_connected())
            .finish()
    }
}

impl Bus {
    /// Connects to `url`. The first connection is retried in the
    /// background like every later one: the replica starts (not ready)
    /// while NATS is away and catches up when it comes.
    pub async fn connect(url: &str) -> Result<Bus, BusError> {
        let connected = Arc::new(AtomicBool::new(false));
        let reconnected = Arc::new(Notify::new());
        let (flag, notify) = (Arc::clone(&connected), Arc::clone(&reconnected));
        let client = async_nats::ConnectOptions::new()
            .name("retroloc-server")
            .no_echo()
            .retry_on_initial_connect()
            .event_callback(move |event| {
                let (flag, notify) = (Arc::clone(&flag), Arc::clone(&notify));
                async move {
                    match event {
                        async_nats::Event::Connected => {
                            flag.store(true, Ordering::SeqCst);
                            tracing::info!("nats connected");
                            notify.notify_waiters();
                        }
                        async_nats::Event::Disconnected => {
                            flag.store(false, Ordering::SeqCst);
                            tracing::warn!("nats connection lost; reconnecting");
                        }
                        other => tracing::debug!(event = %other, "nats"),
                    }
                }
            })
            .connect(url)
            .await
            .map_err(|e| BusError::Connect {
                url: url.to_string(),
                reason: e.to_string(),
            })?;
        let (outgoing, queue) = mpsc::channel(QUEUE);
        tokio::spawn(write_out(client.clone(), queue));
        Ok(Bus {
            client,
            outgoing,
            connected,
            reconnected,
        })
    }

    /// Whether the connection to NATS is up now.
    pub fn is_connected(&self) -> bool {
        self.connected.load(Ordering::SeqCst)
            && self.client.connection_state() == async_nats::connection::State::Connected
    }

    /// Resolves at the next (re)connection.
    pub async fn reconnected(&self) {
        self.reconnected.notified().await;
    }

    /// Queues a message for every other replica; never waits. A full
    /// queue (NATS away for a while) drops it, counted.
    pub fn send(&self, subject: String, payload: Bytes) {
        self.queue(Outgoing::Raw(subject, payload));
    }

    /// Queues a fix made here for the other replicas; never waits.
    pub fn send_fix(&self, building: &str, fix: Arc<FixOut>) {
        self.queue(Outgoing::Fix(building.to_string(), fix));
    }

    fn queue(&self, message: Outgoing) {
        if self.outgoing.try_send(message).is_err() {
            crate::metrics::global().bus_dropped();
        }
    }

    /// Sends a control message to every other replica.
    pub fn control(&self, control: &Control) {
        match serde_json::to_vec(control) {
            Ok(body) => self.send(CONTROL_SUBJECT.to_string(), Bytes::from(body)),
            Err(e) => tracing::error!(error = %e, "control message not serializable"),
        }
    }

    /// Subscribes to a subject.
    pub async fn subscribe(&self, subject: String) -> Result<async_nats::Subscriber, BusError> {
        self.client
            .subscribe(subject.clone())
            .await
            .map_err(|e| BusError::Subscribe {
                subject,
                reason: e.to_string(),
            })
    }

    /// The raw client (requests with several answers, replies).
    pub fn client(&self) -> &async_nats::Client {
        &self.client
    }
}

/// Writes the queued messages to NATS: each time, everything waiting,
/// the fixes of each building in one message.
async fn write_out(client: async_nats::Client, mut queue: mpsc::Receiver<Outgoing>) {
    let mut waiting = Vec::with_capacity(FIXES_PER_MESSAGE);
    while queue.recv_many(&mut waiting, FIXES_PER_MESSAGE).await > 0 {
        // Let the fixes of the next moment join the first: NATS's cost is
        // per message, far more than per byte.
        tokio::time::sleep(LINGER).await;
        while waiting.len() < FIXES_PER_MESSAGE {
            match queue.try_recv() {
                Ok(m) => waiting.push(m),
                Err(_) => break,
            }
        }
        let mut fixes: Vec<(String, Vec<Arc<FixOut>>)> = Vec::new();
        for message in waiting.drain(..) {
            match message {
                Outgoing::Raw(subject, payload) => publish(&client, subject, payload).await,
                Outgoing::Fix(building, fix) => {
                    match fixes.iter_mut().find(|(b, _)| *b == building) {
                        Some((_, list)) => list.push(fix),
                        None => fixes.push((building, vec![fix])),
                    }
                }
            }
        }
        for (building, list) in fixes {
            let refs: Vec<&FixOut> = list.iter().map(|f| &**f).collect();
            match serde_json::to_vec(&refs) {
                Ok(body) => publish(&client, fix_subject(&building), Bytes::from(body)).await,
                Err(e) => tracing::error!(error = %e, "fixes not serializable"),
            }
        }
    }
}

async fn publish(client: &async_nats::Client, subject: String, payload: Bytes) {
    if let Err(e) = client.publish(subject, payload).await {
        crate::metrics::global().bus_dropped();
        tracing::debug!(error = %e, "nats publish failed");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subjects_name_the_building() {
        assert_eq!(fix_subject("paper-lab"), "retroloc.v1.fix.paper-lab");
        assert_eq!(current_subject("b"), "retroloc.v1.current.b");
        assert_eq!(seen_subject("b"), "retroloc.v1.seen.b");
    }
}
