//! Session recordings: what a wearable's session read, pair by pair, kept
//! by the server when the hello asks for it (`"record": true`), for
//! `retroloc survey` to measure the markers from (docs/PROTOCOL.md,
//! "Recordings").
//!
//! A recording's lines are FORMATS.md §8 lines ([`crate::DetectionsLine`]),
//! one per observation, `frame` the observation's sequence number written
//! with at least six digits, `capture_ms` its capture time.

use serde::{Deserialize, Serialize};

/// The most bytes of lines one recording keeps: a walk of an hour at
/// 15 pairs/s with a dozen markers in view stays well under it. Past it
/// the recording stops (`truncated`) and the session goes on.
pub const MAX_RECORDING_BYTES: u64 = 256 * 1024 * 1024;

/// The most recordings a building keeps: a session asking for another is
/// refused (1008) until an admin deletes some, so that sessions cannot fill
/// the store.
pub const MAX_RECORDINGS_PER_BUILDING: usize = 64;

/// A recording, without its lines.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RecordingInfo {
    /// Identifier (`rec_` and 12 hex digits).
    pub id: String,
    /// The building.
    pub building: String,
    /// The user whose session it records.
    pub user: String,
    /// The session's ID (as in its welcome).
    pub session: String,
    /// When the session opened, ms since the epoch.
    pub started_ms: u64,
    /// When its last lines were stored, ms since the epoch.
    pub updated_ms: u64,
    /// Whether the session has ended (no more lines come).
    pub ended: bool,
    /// Whether lines were left out: the recording reached
    /// [`MAX_RECORDING_BYTES`], or the store refused its lines for longer
    /// than the server retries.
    pub truncated: bool,
    /// Observations stored (one line each).
    pub observations: u64,
    /// Bytes of lines stored.
    pub bytes: u64,
}

/// The recordings of a building (`GET /v1/buildings/{building}/recordings`),
/// oldest first.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RecordingList {
    /// The recordings.
    pub recordings: Vec<RecordingInfo>,
}

/// The `frame` of observation `seq` in a recording's lines: at least six
/// digits, so that the lines' frames sort as their sequence numbers do.
pub fn recording_frame(seq: u64) -> String {
    format!("{seq:06}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_sort_as_their_sequence_numbers() {
        let frames: Vec<String> = [3u64, 17, 999_999, 1_000_000]
            .into_iter()
            .map(recording_frame)
            .collect();
        assert_eq!(frames[0], "000003");
        assert_eq!(frames[2], "999999");
        // Past six digits the frame grows; numbers of one walk sort within
        // a width.
        assert_eq!(frames[3], "1000000");
    }
}
