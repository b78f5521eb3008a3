//! Which markers of a building's map the fixes use: per marker ID, how
//! many fixes of the current map version used it (`FixOut::markers`) and
//! when the last did, for the map warnings' "unseen markers".
//!
//! Counted in the building's feed ([`crate::state::BuildingHub::receive`]),
//! which carries the fixes of every replica, so that every replica that
//! follows the building counts the same fixes. The map version each fix
//! names decides: a fix of a newer version than the counts' starts them
//! again, a fix of an older one (a session that has not moved to the push
//! yet) is not counted. One short lock and a map update a marker: a few
//! hundred nanoseconds beside a solve of tens of microseconds.
//!
//! The counts live in memory, from when the replica loaded the building.
//! A replica that loads it asks the others for theirs
//! (`retroloc.v1.seen.<building>`, [`crate::replica`]) and [merges](SeenCounts::merge)
//! them: each of them counted the same feed, so the merge takes the
//! larger of two counts, never their sum, and a fix counted both here and
//! there is counted once.

use std::collections::HashMap;
use std::sync::Mutex;

use retroloc_proto::wire::{FixOut, MarkerSeen, SeenReport};

/// Marker IDs counted at most (a map's markers; a fix only names markers
/// of its map, so this is never reached but by a broken replica).
pub const MAX_COUNTED_MARKERS: usize = 1 << 20;

#[derive(Debug, Default)]
struct Counts {
    /// The map version counted (0: none yet).
    version: u64,
    /// Fixes of that version counted.
    fixes: u64,
    /// When the counting began, ms since the epoch.
    started_ms: u64,
    /// By marker ID: fixes that used it, and the latest one's `answer_ms`.
    markers: HashMap<u64, (u64, u64)>,
}

impl Counts {
    /// Adds `n` uses of `id`, the last at `last_ms` (or keeps the larger
    /// count, for a merge).
    fn add(&mut self, id: u64, n: u64, last_ms: u64, merge: bool) {
        let full = self.markers.len() >= MAX_COUNTED_MARKERS;
        match self.markers.get_mut(&id) {
            Some((count, last)) => {
                *count = if merge { (*count).max(n) } else { *count + n };
                *last = (*last).max(last_ms);
            }
            None if !full => {
                self.markers.insert(id, (n, last_ms));
            }
            None => {}
        }
    }
}

/// The counts of one building.
#[derive(Debug)]
pub struct SeenCounts {
    counts: Mutex<Counts>,
}

impl SeenCounts {
    /// Counts that begin now (`started_ms`).
    pub fn new(started_ms: u64) -> Self {
        SeenCounts {
            counts: Mutex::new(Counts {
                started_ms,
                ..Counts::default()
            }),
        }
    }

    /// Counts one fix of the feed.
    pub fn count(&self, fix: &FixOut) {
        if fix.markers.is_empty() {
            return;
        }
        let Ok(mut c) = self.counts.lock() else {
            return;
        };
        if fix.map_version > c.version {
            c.version = fix.map_version;
            c.fixes = 0;
            c.markers.clear();
        } else if fix.map_version < c.version {
            return;
        }
        c.fixes += 1;
        for &id in &fix.markers {
            c.add(id, 1, fix.answer_ms, false);
        }
    }

    /// Takes another replica's counts of the same feed: of a newer
    /// version, they replace these; of the same, each count is the larger
    /// of the two; of an older, they are ignored. The counting began at
    /// the earlier of the two starts.
    pub fn merge(&self, other: &SeenReport) {
        let Ok(mut c) = self.counts.lock() else {
            return;
        };
        if other.version > c.version {
            c.version = other.version;
            c.fixes = 0;
            c.markers.clear();
        } else if other.version < c.version {
            return;
        }
        c.fixes = c.fixes.max(other.fixes);
        c.started_ms = c.started_ms.min(other.started_ms);
        for m in &other.markers {
            c.add(m.id, m.fixes, m.last_ms, true);
        }
    }

    /// The counts now, markers in ID order.
    pub fn snapshot(&self) -> SeenReport {
        let Ok(c) = self.counts.lock() else {
            return SeenReport {
                version: 0,
                fixes: 0,
                started_ms: 0,
                markers: Vec::new(),
            };
        };
        let mut markers: Vec<MarkerSeen> = c
            .markers
            .iter()
            .map(|(&id, &(fixes, last_ms))| MarkerSeen { id, fixes, last_ms })
            .collect();
        markers.sort_unstable_by_key(|m| m.id);
        SeenReport {
            version: c.version,
            fixes: c.fixes,
            started_ms: c.started_ms,
            markers,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(version: u64, markers: &[u64], answer_ms: u64) -> FixOut {
        let mut f = FixOut::without_fix("b", version, None, 0);
        f.markers = markers.to_vec();
        f.answer_ms = answer_ms;
        f
    }

    #[test]
    fn counts_follow_the_newest_version_of_the_fixes() {
        let seen = SeenCounts::new(5);
        seen.count(&fix(1, &[17, 42], 100));
        seen.count(&fix(1, &[17], 90));
        // No markers: no fix to count.
        seen.count(&fix(1, &[], 200));
        let s = seen.snapshot();
        assert_eq!((s.version, s.fixes, s.started_ms), (1, 2, 5));
        assert_eq!(
            s.markers,
            [
                MarkerSeen {
                    id: 17,
                    fixes: 2,
                    last_ms: 100
                },
                MarkerSeen {
                    id: 42,
                    fixes: 1,
                    last_ms: 100
                }
            ]
        );
        // A fix of version 2 starts again; a late one of version 1 is not
        // counted.
        seen.count(&fix(2, &[45], 300));
        seen.count(&fix(1, &[17], 310));
        let s = seen.snapshot();
        assert_eq!((s.version, s.fixes), (2, 1));
        assert_eq!(s.markers.iter().map(|m| m.id).collect::<Vec<_>>(), [45]);
    }

    #[test]
    fn another_replicas_counts_merge_by_the_larger_never_the_sum() {
        let here = SeenCounts::new(100);
        here.count(&fix(2, &[45], 300));
        // The other replica counted the same fix and two more, from earlier.
        let there = SeenCounts::new(50);
        there.count(&fix(2, &[45], 300));
        there.count(&fix(2, &[45, 17], 320));
        there.count(&fix(2, &[17], 310));
        here.merge(&there.snapshot());
        let s = here.snapshot();
        assert_eq!((s.version, s.fixes, s.started_ms), (2, 3, 50));
        assert_eq!(
            s.markers,
            [
                MarkerSeen {
                    id: 17,
                    fixes: 2,
                    last_ms: 320
                },
                MarkerSeen {
                    id: 45,
                    fixes: 2,
                    last_ms: 320
                }
            ]
        );
        // Counts of an older version change nothing; of a newer, replace.
        let old = SeenCounts::new(0);
        old.count(&fix(1, &[9], 10));
        here.merge(&old.snapshot());
        assert_eq!(here.snapshot(), s);
        let newer = SeenCounts::new(400);
        newer.count(&fix(3, &[9], 500));
        here.merge(&newer.snapshot());
        let s = here.snapshot();
        assert_eq!((s.version, s.fixes, s.started_ms), (3, 1, 50));
        assert_eq!(s.markers.iter().map(|m| m.id).collect::<Vec<_>>(), [9]);
    }
}
