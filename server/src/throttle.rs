//! A feed subscriber's rate limit per user (`?max_hz=`): each user's
//! fixes reach it at most `max_hz` times a second. A fix is never simply
//! dropped: the newest of each user waits for the next tick and replaces
//! any older one waiting, so the last fix of a user who stops always
//! arrives. A map of 1,000 wearers at 15 Hz asks for 2 to 4 Hz each and
//! reads 2,000 to 4,000 fixes a second instead of 15,000.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use retroloc_proto::wire::FixOut;

/// The most fixes one batch message carries (a tick of a larger building
/// goes out as several).
pub const MAX_BATCH: usize = 500;

/// The rates a subscriber may ask for, fixes a second per user.
pub const MAX_HZ_RANGE: std::ops::RangeInclusive<f64> = 0.1..=60.0;

/// Why a `max_hz` is refused.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("max_hz must be a number from 0.1 to 60 fixes a second per user, not {0}")]
pub struct BadRate(pub f64);

/// The newest fix of each user since the last tick.
#[derive(Debug)]
pub struct Throttle {
    period: Duration,
    batch: bool,
    waiting: HashMap<String, Arc<FixOut>>,
}

impl Throttle {
    /// A throttle of `max_hz` fixes a second per user.
    pub fn new(max_hz: f64) -> Result<Throttle, BadRate> {
        if !MAX_HZ_RANGE.contains(&max_hz) {
            return Err(BadRate(max_hz));
        }
        Ok(Throttle {
            period: Duration::from_secs_f64(1.0 / max_hz),
            batch: false,
            waiting: HashMap::new(),
        })
    }

    /// The same, sending each tick's fixes in one message or not.
    pub fn batched(self, batch: bool) -> Throttle {
        Throttle { batch, ..self }
    }

    /// Each tick's fixes go out in one message.
    pub fn batch(&self) -> bool {
        self.batch
    }

    /// The time between two ticks.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Takes a fix: one without a user passes at once (returned); a user's
    /// waits for the next tick, replacing an older one of the same user.
    pub fn offer(&mut self, fix: Arc<FixOut>) -> Option<Arc<FixOut>> {
        match &fix.user {
            Some(user) => {
                match self.waiting.get_mut(user) {
                    Some(slot) => *slot = fix,
                    None => {
                        self.waiting.insert(user.clone(), fix);
                    }
                }
                None
            }
            None => Some(fix),
        }
    }

    /// The tick: every waiting fix, one per user.
    pub fn drain(&mut self) -> Vec<Arc<FixOut>> {
        self.waiting.drain().map(|(_, fix)| fix).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(user: Option<&str>, seq: u64) -> Arc<FixOut> {
        let mut f = FixOut::without_fix("b", 1, Some(seq), 1000 + seq);
        f.user = user.map(str::to_string);
        Arc::new(f)
    }

    #[test]
    fn each_user_keeps_only_the_newest_fix_until_the_tick() {
        let mut t = Throttle::new(4.0).unwrap();
        assert_eq!(t.period(), Duration::from_millis(250));
        for seq in 0..15 {
            assert!(t.offer(fix(Some("alice"), seq)).is_none());
            assert!(t.offer(fix(Some("bob"), 100 + seq)).is_none());
        }
        let mut out: Vec<u64> = t.drain().iter().map(|f| f.seq.unwrap()).collect();
        out.sort_unstable();
        assert_eq!(out, [14, 114], "the newest of each, once");
        assert!(t.drain().is_empty(), "nothing twice");
    }

    #[test]
    fn a_fix_without_a_user_passes_at_once() {
        let mut t = Throttle::new(1.0).unwrap();
        assert_eq!(t.offer(fix(None, 3)).and_then(|f| f.seq), Some(3));
        assert!(t.drain().is_empty());
    }

    #[test]
    fn rates_outside_the_range_are_refused() {
        for bad in [0.0, -1.0, 0.05, 61.0, f64::NAN, f64::INFINITY] {
            assert!(Throttle::new(bad).is_err(), "{bad}");
        }
        assert!(Throttle::new(0.1).is_ok() && Throttle::new(60.0).is_ok());
    }
}
