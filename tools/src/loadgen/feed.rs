//! `retroloc loadgen --subscribe`: one live-feed subscriber on each server
//! (`/v1/buildings/{building}/feed`), and the latency from a wearable
//! receiving its fix to each feed showing the same fix (the same user and
//! `seq`), for every pair of the server that made the fix and the server
//! whose feed shows it. With replicas that share their fixes (a fix made
//! on replica A is published again on replica B's feed), the pairs of two
//! servers measure that sharing; a server's pair with itself is its own
//! feed, for comparison.
//!
//! Both ends are in this process and take `Instant::now()` when a message
//! is read, so the latency needs no clock common to the servers. It is
//! signed: a server publishes a fix to its feed before it answers the
//! wearable, so its own feed can show a fix first.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use retroloc_proto::wire::FixSummary;
use serde::Serialize;
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;

use super::{Server, cut};

/// What is kept of a fix seen on a feed: the wearable (by index) and the
/// `seq` it sent.
type FixKey = (u32, u64);

/// A signed latency's percentiles, milliseconds (negative: the feed showed
/// the fix before the wearable read it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FeedLatency {
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

impl FeedLatency {
    /// Percentiles (nearest rank) of latencies in microseconds, sorted in
    /// place.
    pub fn of(us: &mut [i64]) -> FeedLatency {
        us.sort_unstable();
        let at = |p: f64| {
            if us.is_empty() {
                return 0.0;
            }
            let rank = ((p * us.len() as f64).ceil() as usize).clamp(1, us.len());
            us[rank - 1] as f64 / 1000.0
        };
        FeedLatency {
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: at(1.0),
        }
    }
}

/// The fixes one server's wearables were answered in the measured window,
/// as seen on one server's feed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FeedPair {
    /// The server (index into the summary's `urls`) that answered the
    /// wearables.
    pub made_on: usize,
    /// The server whose feed was read.
    pub seen_on: usize,
    /// Whether they are one server: its own feed, for comparison.
    pub same_server: bool,
    /// Fixes answered to `made_on`'s wearables in the window.
    pub answered: u64,
    /// Of those, the ones `seen_on`'s feed showed.
    pub seen: u64,
    /// Of those, the ones it never showed (until the subscribers stopped,
    /// a second after the last answer).
    pub missing: u64,
    /// From the wearable reading its fix to the feed showing it (`None`:
    /// no fix seen).
    pub latency: Option<FeedLatency>,
}

/// One feed subscriber's run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FeedSubscriber {
    /// The server whose feed it read.
    pub url: String,
    /// Whether it connected.
    pub connected: bool,
    /// Fix messages it read (any user, the whole run).
    pub fixes: u64,
    /// Fixes the server skipped because the subscriber lagged (the sum of
    /// its `skipped` messages).
    pub skipped: u64,
    /// Why it stopped early, if it did.
    pub error: Option<String>,
}

/// What a subscriber brings back: its summary and when it saw each fix of
/// the load's wearables.
pub(super) struct FeedTally {
    pub summary: FeedSubscriber,
    seen: HashMap<FixKey, Instant>,
}

/// The index of a load wearable from its user ID (`w17`: 17).
pub(super) fn wearable_index(user: &str) -> Option<u32> {
    user.strip_prefix('w')?.parse().ok()
}

/// The user ID of load wearable `index`.
pub(super) fn wearable_user(index: usize) -> String {
    format!("w{index}")
}

/// Connects a subscriber to `server`'s feed with `token` (a `read` token
/// of the building, or the admin's).
async fn connect(server: &Server, token: &str) -> Result<super::Socket, String> {
    let url = format!(
        "{}/v1/buildings/{}/feed?token={token}",
        server.url, server.building
    );
    // Fixes are some 800 bytes; the feed's rate is the whole load's.
    let config = WebSocketConfig::default().read_buffer_size(16 << 10);
    match tokio::time::timeout(
        super::OPEN_TIMEOUT,
        tokio_tungstenite::connect_async_with_config(url.as_str(), Some(config), true),
    )
    .await
    {
        Ok(Ok((ws, _))) => Ok(ws),
        Ok(Err(e)) => Err(format!("feed of {}: connect: {e}", server.url)),
        Err(_) => Err(format!(
            "feed of {}: not open within {:?}",
            server.url,
            super::OPEN_TIMEOUT
        )),
    }
}

/// A subscriber connected to a server's feed, reading until `stop` is set.
pub(super) struct Subscriber {
    url: String,
    ws: Result<super::Socket, String>,
}

impl Subscriber {
    /// Opens the feed of `server` (an error is kept for the summary).
    pub async fn open(server: &Server, token: &str) -> Subscriber {
        Subscriber {
            url: server.url.clone(),
            ws: connect(server, token).await,
        }
    }

    /// Reads fixes until `stop` is set or the feed ends.
    pub async fn run(self, mut stop: watch::Receiver<bool>) -> FeedTally {
        let mut tally = FeedTally {
            summary: FeedSubscriber {
                url: self.url,
                ..FeedSubscriber::default()
            },
            seen: HashMap::new(),
        };
        let mut ws = match self.ws {
            Ok(ws) => ws,
            Err(e) => {
                tally.summary.error = Some(e);
                return tally;
            }
        };
        tally.summary.connected = true;
        loop {
            tokio::select! {
                biased;
                _ = stop.wait_for(|&s| s) => break,
                m = ws.next() => match m {
                    Some(Ok(Message::Text(t))) => tally.read(t.as_str()),
                    Some(Ok(Message::Close(f))) => {
                        tally.summary.error = Some(format!("feed closed by the server: {f:?}"));
                        break;
                    }
                    Some(Ok(_)) => {}
                    Some(Err(e)) => {
                        tally.summary.error = Some(format!("feed: {e}"));
                        break;
                    }
                    None => {
                        tally.summary.error = Some("feed ended".into());
                        break;
                    }
                },
            }
        }
        let _ = ws.close(None).await;
        tally
    }
}

impl FeedTally {
    /// The tally of a subscriber of `url` whose task was lost.
    pub fn lost(url: &str) -> FeedTally {
        FeedTally {
            summary: FeedSubscriber {
                url: url.into(),
                error: Some("the subscriber's task failed".into()),
                ..FeedSubscriber::default()
            },
            seen: HashMap::new(),
        }
    }

    /// Tallies one feed message.
    fn read(&mut self, text: &str) {
        let at = Instant::now();
        let Ok(msg) = serde_json::from_str::<FixSummary>(text) else {
            self.summary.error = Some(format!("unreadable feed message: {}", cut(text)));
            return;
        };
        match msg.kind.as_ref() {
            "fix" => {
                self.summary.fixes += 1;
                let index = msg.user.as_deref().and_then(wearable_index);
                if let (Some(index), Some(seq)) = (index, msg.seq) {
                    self.seen.entry((index, seq)).or_insert(at);
                }
            }
            "skipped" => self.summary.skipped += msg.count.unwrap_or(0),
            _ => {}
        }
    }
}

/// How long the subscribers keep reading after the last wearable is done:
/// long enough for a fix to travel to another replica's feed.
pub(super) const FEED_DRAIN: Duration = Duration::from_secs(1);

/// One wearable's fixes answered in the window: its index, the server that
/// answered it, and each fix's `seq` with when the wearable read it.
pub(super) struct Answered {
    pub wearable: usize,
    pub server: usize,
    pub fixes: Vec<(u64, Instant)>,
}

/// Every (made on, seen on) pair of `servers` servers from the wearables'
/// answered fixes and the subscribers' tallies (`feeds[y]` read server
/// `y`'s feed). Subscribers that never connected have no pairs.
pub(super) fn pairs(servers: usize, answered: &[Answered], feeds: &[FeedTally]) -> Vec<FeedPair> {
    let mut out = Vec::new();
    for made_on in 0..servers {
        for (seen_on, feed) in feeds.iter().enumerate() {
            if !feed.summary.connected {
                continue;
            }
            let mut pair = FeedPair {
                made_on,
                seen_on,
                same_server: made_on == seen_on,
                ..FeedPair::default()
            };
            let mut latencies_us = Vec::new();
            for a in answered.iter().filter(|a| a.server == made_on) {
                let Ok(index) = u32::try_from(a.wearable) else {
                    continue;
                };
                for &(seq, read_at) in &a.fixes {
                    pair.answered += 1;
                    match feed.seen.get(&(index, seq)) {
                        Some(&seen_at) => {
                            pair.seen += 1;
                            latencies_us.push(signed_us(read_at, seen_at));
                        }
                        None => pair.missing += 1,
                    }
                }
            }
            pair.latency = (!latencies_us.is_empty()).then(|| FeedLatency::of(&mut latencies_us));
            out.push(pair);
        }
    }
    out
}

/// `to - from` in microseconds, negative when `to` came first.
fn signed_us(from: Instant, to: Instant) -> i64 {
    let us = |d: Duration| i64::try_from(d.as_micros()).unwrap_or(i64::MAX);
    match to.checked_duration_since(from) {
        Some(d) => us(d),
        None => -us(from.duration_since(to)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_match_by_wearable_and_seq_and_count_the_missing() {
        let t0 = Instant::now();
        let ms = |m: u64| t0 + Duration::from_millis(m);
        let answered = [
            Answered {
                wearable: 0,
                server: 0,
                fixes: vec![(1, ms(10)), (2, ms(20))],
            },
            Answered {
                wearable: 1,
                server: 1,
                fixes: vec![(1, ms(15))],
            },
        ];
        let feed = |seen: &[(FixKey, Instant)]| FeedTally {
            summary: FeedSubscriber {
                connected: true,
                ..FeedSubscriber::default()
            },
            seen: seen.iter().copied().collect(),
        };
        // Server 0's feed shows its own fixes (one before the wearable read
        // it) and none of server 1's; server 1's shows everything late.
        let feeds = [
            feed(&[((0, 1), ms(9)), ((0, 2), ms(22))]),
            feed(&[((0, 1), ms(40)), ((0, 2), ms(45)), ((1, 1), ms(16))]),
        ];
        let p = pairs(2, &answered, &feeds);
        let get = |x: usize, y: usize| p.iter().find(|q| (q.made_on, q.seen_on) == (x, y)).unwrap();
        let own = get(0, 0);
        assert!(own.same_server);
        assert_eq!((own.answered, own.seen, own.missing), (2, 2, 0));
        let l = own.latency.unwrap();
        assert_eq!((l.p50_ms, l.max_ms), (-1.0, 2.0));
        let shared = get(0, 1);
        assert_eq!((shared.seen, shared.missing), (2, 0));
        let l = shared.latency.unwrap();
        assert_eq!((l.p50_ms, l.max_ms), (25.0, 30.0));
        let lost = get(1, 0);
        assert_eq!((lost.answered, lost.seen, lost.missing), (1, 0, 1));
        assert!(lost.latency.is_none());
        assert_eq!(get(1, 1).latency.map(|l| l.max_ms), Some(1.0));
        assert_eq!(wearable_index(&wearable_user(17)), Some(17));
        assert_eq!(wearable_index("alice"), None);
    }
}
