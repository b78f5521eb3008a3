//! What one client may cost the server: the frame sizes a camera may
//! declare, the connections a token may hold open, the HTTP requests a
//! token may make per second, and the revocations that close a token's
//! open connections. Every limit is a setting of [`crate::Config`]
//! (docs/PROTOCOL.md, "Limits").

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use retroloc_core::CameraModel;
use tokio::sync::watch;

use crate::auth::Principal;
use crate::error::AppError;

/// A token bucket: `rate` events per second, bursts of `2 * rate`.
#[derive(Debug, Clone)]
pub struct RateLimit {
    rate: f64,
    tokens: f64,
    last: Instant,
}

impl RateLimit {
    /// A full bucket.
    pub fn new(rate: f64) -> Self {
        RateLimit {
            rate,
            tokens: 2.0 * rate,
            last: Instant::now(),
        }
    }

    /// Takes one token at `now`; `false` if the bucket is empty.
    pub fn allow(&mut self, now: Instant) -> bool {
        self.refill(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }

    fn refill(&mut self, now: Instant) {
        let dt = now.saturating_duration_since(self.last).as_secs_f64();
        self.last = now;
        self.tokens = (self.tokens + dt * self.rate).min(2.0 * self.rate);
    }

    /// Whether the bucket is full again at `now` (an idle client).
    fn is_full(&mut self, now: Instant) -> bool {
        self.refill(now);
        self.tokens >= 2.0 * self.rate
    }

    /// How long until one token is there.
    fn wait(&self) -> Duration {
        Duration::from_secs_f64(((1.0 - self.tokens) / self.rate).max(0.0))
    }
}

/// The frame sizes a camera may declare.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLimits {
    /// Widest or tallest frame, pixels.
    pub max_side: u32,
    /// Most pixels in a frame.
    pub max_pixels: u64,
}

impl FrameLimits {
    /// Refuses a frame size over the limits, naming it.
    pub fn check(&self, width: u32, height: u32) -> Result<(), String> {
        let pixels = u64::from(width) * u64::from(height);
        if width > self.max_side || height > self.max_side || pixels > self.max_pixels {
            return Err(format!(
                "a {width}x{height} frame is over this server's limits ({} pixels a side, {} pixels in all)",
                self.max_side, self.max_pixels
            ));
        }
        Ok(())
    }

    /// Refuses a camera whose frames are over the limits.
    pub fn check_camera(&self, camera: &CameraModel) -> Result<(), String> {
        self.check(camera.width, camera.height)
    }

    /// A camera from outside (a camera file's text: camera.json or an
    /// OpenCV calibration), parsed and checked against the limits; the
    /// error names `place`.
    pub fn camera_from_text(&self, text: &str, place: &str) -> Result<CameraModel, String> {
        let camera =
            retroloc_proto::camera::parse_any_camera(text).map_err(|e| format!("{place}: {e}"))?;
        self.check_camera(&camera)
            .map_err(|e| format!("{place}: {e}"))?;
        Ok(camera)
    }

    /// A camera from a parsed camera file, checked against the limits.
    pub fn camera_from_file(
        &self,
        file: &retroloc_proto::CameraFile,
        place: &str,
    ) -> Result<CameraModel, String> {
        let camera = file.to_model().map_err(|e| format!("{place}: {e}"))?;
        self.check_camera(&camera)
            .map_err(|e| format!("{place}: {e}"))?;
        Ok(camera)
    }
}

/// Counts the WebSocket and SSE connections of each building token.
#[derive(Debug)]
pub struct ConnectionLimiter {
    max: usize,
    open: Arc<Mutex<HashMap<String, usize>>>,
}

/// Held while a connection is open; gives its place back when dropped.
#[derive(Debug)]
pub struct ConnectionGuard {
    token_id: Option<String>,
    open: Arc<Mutex<HashMap<String, usize>>>,
}

impl Drop for ConnectionGuard {
    fn drop(&mut self) {
        let (Some(id), Ok(mut open)) = (self.token_id.take(), self.open.lock()) else {
            return;
        };
        if let Some(n) = open.get_mut(&id) {
            *n -= 1;
            if *n == 0 {
                open.remove(&id);
            }
        }
    }
}

impl ConnectionLimiter {
    /// At most `max` connections per token.
    pub fn new(max: usize) -> Self {
        ConnectionLimiter {
            max,
            open: Arc::default(),
        }
    }

    /// A place for one more connection of `principal` (the admin is not
    /// counted), or 429 if its token holds the most already.
    pub fn acquire(&self, principal: &Principal) -> Result<ConnectionGuard, AppError> {
        let token_id = match principal {
            Principal::Admin => None,
            Principal::Building { token_id, .. } => Some(token_id.clone()),
        };
        if let Some(id) = &token_id {
            let mut open = self
                .open
                .lock()
                .map_err(|_| AppError::Internal("connection table poisoned".into()))?;
            let n = open.entry(id.clone()).or_insert(0);
            if *n >= self.max {
                return Err(AppError::TooManyRequests {
                    message: format!(
                        "this token has {} connections open, the most this server allows; close one first",
                        self.max
                    ),
                    retry_after_s: 1,
                });
            }
            *n += 1;
        }
        Ok(ConnectionGuard {
            token_id,
            open: Arc::clone(&self.open),
        })
    }

    /// Connections open on a token now.
    pub fn open(&self, token_id: &str) -> usize {
        self.open
            .lock()
            .map_or(0, |o| o.get(token_id).copied().unwrap_or(0))
    }

    /// The tokens that have connections open now.
    pub fn open_tokens(&self) -> Vec<String> {
        self.open
            .lock()
            .map(|open| open.keys().cloned().collect())
            .unwrap_or_default()
    }
}

/// Buckets idle clients are forgotten from once this many are kept.
const PRUNE_AT: usize = 4096;

/// Token buckets of HTTP requests, one per building token.
#[derive(Debug)]
pub struct RequestLimiter {
    rate: f64,
    buckets: Mutex<HashMap<String, RateLimit>>,
}

impl RequestLimiter {
    /// `rate` requests per second per token (bursts of twice as many);
    /// 0 or less: no limit.
    pub fn new(rate: f64) -> Self {
        RequestLimiter {
            rate,
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Counts one request of `principal` (the admin is not limited); 429
    /// with the wait if its token is over its rate.
    pub fn allow(&self, principal: &Principal) -> Result<(), AppError> {
        let Principal::Building { token_id, .. } = principal else {
            return Ok(());
        };
        if self.rate <= 0.0 {
            return Ok(());
        }
        let now = Instant::now();
        let mut buckets = self
            .buckets
            .lock()
            .map_err(|_| AppError::Internal("rate table poisoned".into()))?;
        if buckets.len() >= PRUNE_AT && !buckets.contains_key(token_id) {
            buckets.retain(|_, b| !b.is_full(now));
        }
        let bucket = buckets
            .entry(token_id.clone())
            .or_insert_with(|| RateLimit::new(self.rate));
        if bucket.allow(now) {
            Ok(())
        } else {
            Err(AppError::TooManyRequests {
                message: format!(
                    "rate limit: this token may make {} requests per second",
                    self.rate
                ),
                retry_after_s: bucket.wait().as_secs().max(1),
            })
        }
    }
}

/// The tokens revoked while the server runs, so that their open sessions
/// and feeds close (new requests are refused by the store).
#[derive(Debug)]
pub struct Revocations {
    revoked: watch::Sender<Arc<HashSet<String>>>,
}

impl Default for Revocations {
    fn default() -> Self {
        Revocations {
            revoked: watch::channel(Arc::new(HashSet::new())).0,
        }
    }
}

impl Revocations {
    /// Marks a token revoked: its connections close.
    pub fn revoke(&self, token_id: &str) {
        self.revoked.send_modify(|set| {
            Arc::make_mut(set).insert(token_id.to_string());
        });
    }

    /// A watch of the revoked set, for a connection of `principal`.
    pub fn watch(&self) -> watch::Receiver<Arc<HashSet<String>>> {
        self.revoked.subscribe()
    }
}

/// Resolves once `principal`'s token is revoked; never for the admin.
pub async fn until_revoked(principal: &Principal, rx: &mut watch::Receiver<Arc<HashSet<String>>>) {
    let Principal::Building { token_id, .. } = principal else {
        return std::future::pending().await;
    };
    if rx.wait_for(|set| set.contains(token_id)).await.is_err() {
        std::future::pending::<()>().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::Role;

    fn token(id: &str) -> Principal {
        Principal::Building {
            building: "b".into(),
            role: Role::Submit,
            token_id: id.into(),
        }
    }

    #[test]
    fn rate_limit_refills() {
        let t0 = Instant::now();
        let mut r = RateLimit::new(2.0);
        assert!((0..4).all(|_| r.allow(t0)));
        assert!(!r.allow(t0));
        assert!(r.allow(t0 + Duration::from_millis(600)));
    }

    #[test]
    fn frame_limits_name_the_size() {
        let l = FrameLimits {
            max_side: 4096,
            max_pixels: 4 << 20,
        };
        assert!(l.check(640, 480).is_ok());
        assert!(l.check(2048, 2048).is_ok());
        let e = l.check(16000, 16000).unwrap_err();
        assert!(e.contains("16000x16000"), "{e}");
        assert!(l.check(4096, 2048).is_err());
        assert!(l.check(u32::MAX, u32::MAX).is_err());
    }

    #[test]
    fn connections_are_counted_per_token_and_given_back() {
        let l = ConnectionLimiter::new(2);
        let a = l.acquire(&token("a")).unwrap();
        let _a2 = l.acquire(&token("a")).unwrap();
        assert!(matches!(
            l.acquire(&token("a")),
            Err(AppError::TooManyRequests { .. })
        ));
        let _b = l.acquire(&token("b")).unwrap();
        let _admin = (0..5)
            .map(|_| l.acquire(&Principal::Admin).unwrap())
            .collect::<Vec<_>>();
        drop(a);
        assert_eq!(l.open("a"), 1);
        assert!(l.acquire(&token("a")).is_ok());
    }

    #[test]
    fn requests_are_limited_per_token_not_for_the_admin() {
        let l = RequestLimiter::new(5.0);
        assert!((0..10).all(|_| l.allow(&token("a")).is_ok()));
        assert!(l.allow(&token("a")).is_err());
        assert!(l.allow(&token("b")).is_ok());
        assert!((0..100).all(|_| l.allow(&Principal::Admin).is_ok()));
        let off = RequestLimiter::new(0.0);
        assert!((0..100).all(|_| off.allow(&token("a")).is_ok()));
    }

    #[tokio::test]
    async fn a_revocation_reaches_the_tokens_connections_only() {
        let r = Revocations::default();
        let (mut a, mut b) = (r.watch(), r.watch());
        r.revoke("a");
        tokio::time::timeout(Duration::from_secs(1), until_revoked(&token("a"), &mut a))
            .await
            .unwrap();
        let other = tokio::time::timeout(
            Duration::from_millis(50),
            until_revoked(&token("b"), &mut b),
        )
        .await;
        assert!(other.is_err(), "b was not revoked");
    }
}
