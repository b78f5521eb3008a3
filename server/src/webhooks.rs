//! Webhooks (docs/PROTOCOL.md, Webhooks): each building's hub keeps its
//! registered hooks, each with one worker task and a bounded queue. The
//! zone and floor events of the fixes made on this replica are offered to
//! every hook that wants their kind with `try_send`, never waiting: a
//! full queue drops the event and counts it, so a slow or dead endpoint
//! never slows a session. The worker POSTs one event at a time, in order,
//! signed with the hook's secret, and retries a failed attempt after
//! [`BACKOFF`] before giving the event up.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use hmac::{Hmac, Mac};
use retroloc_proto::wire::{
    Delivery, DeliveryOutcome, EventKind, ServerMessage, WebhookDeliveries,
};
use sha2::Sha256;
use tokio::sync::{mpsc, watch};

use crate::store::{WebhookRecord, now_ms};

/// Hooks a building may have at most.
pub const MAX_HOOKS_PER_BUILDING: usize = 16;

/// The longest URL a hook may have, bytes.
pub const MAX_URL_BYTES: usize = 2048;

/// How long one attempt may take (connecting, sending, the answer's
/// status line).
pub const ATTEMPT_TIMEOUT: Duration = Duration::from_secs(5);

/// The waits before the 2nd, 3rd, … attempt of one event: six attempts in
/// all, then the event is dropped.
pub const BACKOFF: [Duration; 5] = [
    Duration::from_millis(500),
    Duration::from_secs(1),
    Duration::from_secs(2),
    Duration::from_secs(4),
    Duration::from_secs(8),
];

/// The header naming the hook.
pub const HEADER_HOOK: &str = "x-retroloc-webhook";
/// The header with the attempt's time, ms since the epoch.
pub const HEADER_TIMESTAMP: &str = "x-retroloc-timestamp";
/// The header with the signature, `sha256=<hex>`.
pub const HEADER_SIGNATURE: &str = "x-retroloc-signature";

/// Why a webhook URL is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UrlError {
    /// Longer than [`MAX_URL_BYTES`].
    #[error("url: {0} bytes, more than the {MAX_URL_BYTES} allowed")]
    TooLong(usize),
    /// Not a URL.
    #[error("url: not a URL: {0}")]
    Malformed(String),
    /// Neither `http` nor `https`.
    #[error("url: scheme \"{0}\" is not http or https")]
    Scheme(String),
    /// No host.
    #[error("url: no host")]
    NoHost,
    /// A user name or password in the URL.
    #[error("url: user info (user:password@) is not allowed")]
    UserInfo,
}

/// Checks a hook's URL: `http` or `https`, a host, no user info, at most
/// [`MAX_URL_BYTES`].
pub fn check_url(url: &str) -> Result<(), UrlError> {
    if url.len() > MAX_URL_BYTES {
        return Err(UrlError::TooLong(url.len()));
    }
    let parsed = reqwest::Url::parse(url).map_err(|e| UrlError::Malformed(e.to_string()))?;
    if !matches!(parsed.scheme(), "http" | "https") {
        return Err(UrlError::Scheme(parsed.scheme().to_string()));
    }
    if parsed.host_str().is_none_or(str::is_empty) {
        return Err(UrlError::NoHost);
    }
    if !parsed.username().is_empty() || parsed.password().is_some() {
        return Err(UrlError::UserInfo);
    }
    Ok(())
}

/// The signature of a delivery: hex HMAC-SHA256, keyed with the whole
/// secret (`whs_…` as text), of `"<timestamp>.<body>"`.
pub fn sign(secret: &str, timestamp_ms: u64, body: &[u8]) -> String {
    // HMAC takes a key of any length: `new_from_slice` cannot fail.
    let Ok(mut mac) = Hmac::<Sha256>::new_from_slice(secret.as_bytes()) else {
        return String::new();
    };
    mac.update(timestamp_ms.to_string().as_bytes());
    mac.update(b".");
    mac.update(body);
    hex::encode(mac.finalize().into_bytes())
}

/// The kind of a feed message, if it is an event a hook may want.
fn kind_of(message: &ServerMessage) -> Option<EventKind> {
    match message {
        ServerMessage::ZoneEnter(_) => Some(EventKind::ZoneEnter),
        ServerMessage::ZoneExit(_) => Some(EventKind::ZoneExit),
        ServerMessage::FloorChange(_) => Some(EventKind::FloorChange),
        _ => None,
    }
}

/// The user and `seq` of an event.
fn user_seq(message: &ServerMessage) -> (String, Option<u64>) {
    match message {
        ServerMessage::ZoneEnter(e) | ServerMessage::ZoneExit(e) => (e.user.clone(), e.seq),
        ServerMessage::FloorChange(e) => (e.user.clone(), e.seq),
        _ => (String::new(), None),
    }
}

/// The HTTP client of every hook: no redirects followed (a 3xx is a
/// failed attempt), [`ATTEMPT_TIMEOUT`] per attempt.
fn client() -> Result<&'static reqwest::Client, String> {
    static CLIENT: OnceLock<Result<reqwest::Client, String>> = OnceLock::new();
    CLIENT
        .get_or_init(|| {
            reqwest::Client::builder()
                .redirect(reqwest::redirect::Policy::none())
                .timeout(ATTEMPT_TIMEOUT)
                .user_agent(concat!("retroloc-server/", env!("CARGO_PKG_VERSION")))
                .build()
                .map_err(|e| format!("webhook HTTP client: {e}"))
        })
        .as_ref()
        .map_err(Clone::clone)
}

/// A hook's counters and its recent deliveries, on this replica.
#[derive(Debug, Default)]
struct Stats {
    delivered: u64,
    attempts_failed: u64,
    dropped_queue_full: u64,
    dropped_after_retries: u64,
    last_status: Option<u16>,
    last_error: Option<String>,
    last_delivered_ms: Option<u64>,
    recent: VecDeque<Delivery>,
}

impl Stats {
    fn settle(&mut self, delivery: Delivery) {
        if self.recent.len() >= WebhookDeliveries::RECENT {
            self.recent.pop_front();
        }
        self.recent.push_back(delivery);
    }
}

/// One registered hook with its queue; its worker stops when it is
/// dropped.
#[derive(Debug)]
struct Hook {
    record: WebhookRecord,
    queue: mpsc::Sender<ServerMessage>,
    capacity: usize,
    stats: Arc<Mutex<Stats>>,
    /// Dropped with the hook: the worker sees the channel close and stops,
    /// even in the middle of an attempt or a back-off.
    _stop: watch::Sender<()>,
}

impl Hook {
    /// The hook of `record` with a queue of `capacity`, its worker started.
    fn start(record: WebhookRecord, capacity: usize) -> Hook {
        let capacity = capacity.max(1);
        let (queue, rx) = mpsc::channel(capacity);
        let (stop, stopped) = watch::channel(());
        let stats = Arc::new(Mutex::new(Stats::default()));
        tokio::spawn(work(
            Target {
                id: record.id.clone(),
                url: record.url.clone(),
                secret: record.secret.clone(),
            },
            rx,
            stopped,
            Arc::clone(&stats),
        ));
        Hook {
            record,
            queue,
            capacity,
            stats,
            _stop: stop,
        }
    }

    /// Queues `message` without waiting; counts it if the queue is full.
    fn offer(&self, message: &ServerMessage, kind: EventKind) {
        if !self.record.events.contains(&kind) {
            return;
        }
        if let Err(e) = self.queue.try_send(message.clone()) {
            let full = matches!(e, mpsc::error::TrySendError::Full(_));
            if let Ok(mut s) = self.stats.lock() {
                if full {
                    s.dropped_queue_full += 1;
                    crate::metrics::global().webhook_queue_full();
                    let (user, seq) = user_seq(message);
                    s.settle(Delivery {
                        event: kind,
                        seq,
                        user,
                        status: None,
                        attempts: 0,
                        outcome: DeliveryOutcome::QueueFull,
                        at_ms: now_ms(),
                    });
                }
            }
        }
    }

    fn deliveries(&self) -> WebhookDeliveries {
        let queued = (self.capacity - self.queue.capacity().min(self.capacity)) as u64;
        let Ok(s) = self.stats.lock() else {
            return WebhookDeliveries {
                id: self.record.id.clone(),
                queued,
                delivered: 0,
                attempts_failed: 0,
                dropped_queue_full: 0,
                dropped_after_retries: 0,
                last_status: None,
                last_error: Some("statistics lock poisoned".into()),
                last_delivered_ms: None,
                recent: Vec::new(),
            };
        };
        WebhookDeliveries {
            id: self.record.id.clone(),
            queued,
            delivered: s.delivered,
            attempts_failed: s.attempts_failed,
            dropped_queue_full: s.dropped_queue_full,
            dropped_after_retries: s.dropped_after_retries,
            last_status: s.last_status,
            last_error: s.last_error.clone(),
            last_delivered_ms: s.last_delivered_ms,
            recent: s.recent.iter().cloned().collect(),
        }
    }
}

/// What a worker needs of its hook.
struct Target {
    id: String,
    url: String,
    secret: String,
}

/// A hook's worker: one event at a time, until the hook is dropped.
async fn work(
    target: Target,
    mut rx: mpsc::Receiver<ServerMessage>,
    mut stopped: watch::Receiver<()>,
    stats: Arc<Mutex<Stats>>,
) {
    loop {
        let message = tokio::select! {
            biased;
            _ = stopped.changed() => return,
            m = rx.recv() => match m {
                Some(m) => m,
                None => return,
            },
        };
        tokio::select! {
            biased;
            _ = stopped.changed() => return,
            () = deliver(&target, &message, &stats) => {}
        }
    }
}

/// Delivers one event: up to `1 + BACKOFF.len()` attempts.
async fn deliver(target: &Target, message: &ServerMessage, stats: &Mutex<Stats>) {
    let Some(kind) = kind_of(message) else {
        return;
    };
    let (user, seq) = user_seq(message);
    let metrics = crate::metrics::global();
    let body = match serde_json::to_vec(message) {
        Ok(b) => b,
        Err(e) => {
            tracing::error!(hook = %target.id, error = %e, "webhook event does not serialize");
            return;
        }
    };
    let mut attempts = 0u32;
    let mut status = None;
    loop {
        attempts += 1;
        let (ok, got, error) = attempt(target, &body).await;
        status = got.or(status);
        if let Ok(mut s) = stats.lock() {
            if got.is_some() {
                s.last_status = got;
            }
            if ok {
                let at_ms = now_ms();
                s.delivered += 1;
                s.last_delivered_ms = Some(at_ms);
                s.settle(Delivery {
                    event: kind,
                    seq,
                    user: user.clone(),
                    status: got,
                    attempts,
                    outcome: DeliveryOutcome::Delivered,
                    at_ms,
                });
            } else {
                s.attempts_failed += 1;
                s.last_error = error.clone();
            }
        }
        if ok {
            metrics.webhook_delivered();
            return;
        }
        metrics.webhook_attempt_failed();
        let Some(wait) = BACKOFF.get(attempts as usize - 1) else {
            break;
        };
        tracing::debug!(hook = %target.id, attempts, error = ?error, "webhook attempt failed; retrying");
        tokio::time::sleep(*wait).await;
    }
    tracing::warn!(hook = %target.id, attempts, "webhook event dropped after every attempt failed");
    metrics.webhook_gave_up();
    if let Ok(mut s) = stats.lock() {
        s.dropped_after_retries += 1;
        s.settle(Delivery {
            event: kind,
            seq,
            user,
            status,
            attempts,
            outcome: DeliveryOutcome::Dropped,
            at_ms: now_ms(),
        });
    }
}

/// One attempt: whether it was delivered, the status if any, the fault
/// if not.
async fn attempt(target: &Target, body: &[u8]) -> (bool, Option<u16>, Option<String>) {
    let client = match client() {
        Ok(c) => c,
        Err(e) => return (false, None, Some(e)),
    };
    let timestamp = now_ms();
    let signature = sign(&target.secret, timestamp, body);
    let sent = client
        .post(&target.url)
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .header(HEADER_HOOK, &target.id)
        .header(HEADER_TIMESTAMP, timestamp.to_string())
        .header(HEADER_SIGNATURE, format!("sha256={signature}"))
        .body(body.to_vec())
        .send()
        .await;
    match sent {
        Ok(res) => {
            let code = res.status();
            if code.is_success() {
                (true, Some(code.as_u16()), None)
            } else {
                (false, Some(code.as_u16()), Some(format!("answered {code}")))
            }
        }
        Err(e) if e.is_timeout() => (
            false,
            None,
            Some(format!("no answer within {} s", ATTEMPT_TIMEOUT.as_secs())),
        ),
        Err(e) => (false, None, Some(error_chain(&e))),
    }
}

/// An error with its causes (reqwest's own message says little).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}

/// The hooks of one building, kept by its hub.
#[derive(Debug, Default)]
pub struct Webhooks {
    hooks: Mutex<Vec<Hook>>,
}

impl Webhooks {
    /// Makes the hooks these records: a hook kept keeps its queue and
    /// counters; new ones start with queues of `capacity`; the others
    /// stop. Needs a tokio runtime (it starts tasks).
    pub fn replace(&self, records: Vec<WebhookRecord>, capacity: usize) {
        let Ok(mut hooks) = self.hooks.lock() else {
            return;
        };
        let mut old: Vec<Hook> = std::mem::take(&mut *hooks);
        for record in records {
            match old.iter().position(|h| h.record == record) {
                Some(i) => hooks.push(old.swap_remove(i)),
                None => hooks.push(Hook::start(record, capacity)),
            }
        }
        // `old` is dropped here: its workers stop.
    }

    /// Stops every hook (the building was deleted).
    pub fn clear(&self) {
        if let Ok(mut hooks) = self.hooks.lock() {
            hooks.clear();
        }
    }

    /// Hands `events` (feed messages; fixes are ignored) to the hooks
    /// that want them, never waiting.
    pub fn offer(&self, events: &[ServerMessage]) {
        if events.is_empty() {
            return;
        }
        let Ok(hooks) = self.hooks.lock() else {
            return;
        };
        for event in events {
            let Some(kind) = kind_of(event) else {
                continue;
            };
            for hook in hooks.iter() {
                hook.offer(event, kind);
            }
        }
    }

    /// The deliveries of hook `id`, if this building has it.
    pub fn deliveries(&self, id: &str) -> Option<WebhookDeliveries> {
        let hooks = self.hooks.lock().ok()?;
        hooks
            .iter()
            .find(|h| h.record.id == id)
            .map(Hook::deliveries)
    }

    /// How many hooks run.
    pub fn len(&self) -> usize {
        self.hooks.lock().map_or(0, |h| h.len())
    }

    /// Whether no hook runs.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_are_checked_and_the_fault_named() {
        assert_eq!(check_url("https://hooks.example.com/retroloc?x=1"), Ok(()));
        assert_eq!(check_url("http://127.0.0.1:8080/"), Ok(()));
        for (url, fault) in [
            ("ftp://example.com/", "scheme \"ftp\""),
            ("https://user:pw@example.com/", "user info"),
            ("https://user@example.com/", "user info"),
            ("not a url", "not a URL"),
            ("file:///etc/passwd", "scheme \"file\""),
        ] {
            let err = check_url(url)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(err.contains(fault), "{url}: {err}");
        }
        let long = format!("https://example.com/{}", "a".repeat(MAX_URL_BYTES));
        assert!(matches!(check_url(&long), Err(UrlError::TooLong(_))));
    }

    #[test]
    fn webhook_signature_is_hmac_sha256_of_timestamp_dot_body() {
        let hmac = |key: &[u8], data: &[u8]| {
            let mut mac = Hmac::<Sha256>::new_from_slice(key).expect("any key length");
            mac.update(data);
            hex::encode(mac.finalize().into_bytes())
        };
        // The primitive: RFC 4231, test case 2.
        assert_eq!(
            hmac(b"Jefe", b"what do ya want for nothing?"),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
        // The signed text: "<timestamp>.<body>", keyed with the secret's text.
        assert_eq!(
            sign("whs_00", 1765630000123, br#"{"type":"zone_enter"}"#),
            hmac(b"whs_00", br#"1765630000123.{"type":"zone_enter"}"#)
        );
    }
}
