//! Overlapping pairing: every usable frame pairs with the newest usable
//! frame of the other LED state before it, so a camera at 30 frames/s with
//! the LEDs alternating every frame gives up to 30 pairs/s (the reference
//! system's non-overlapping pairs gave half that).

use crate::hw::Frame;

/// The newest usable frame of each LED state.
#[derive(Debug)]
pub struct Pairer {
    newest_on: Option<Frame>,
    newest_off: Option<Frame>,
    max_gap: u64,
}

/// A pair: the LED-on and the LED-off frame, and which of them is the
/// newer (the one that completed the pair).
#[derive(Debug, Clone, Copy)]
pub struct PairRef<'a> {
    /// The LED-on frame.
    pub on: &'a Frame,
    /// The LED-off frame.
    pub off: &'a Frame,
}

impl PairRef<'_> {
    /// The newer frame's sequence number.
    pub fn sequence(&self) -> u64 {
        self.on.sequence.max(self.off.sequence)
    }

    /// The capture time of the pair, ms since the epoch: the LED-on
    /// frame's, where the markers and their corners are seen.
    pub fn capture_ms(&self) -> u64 {
        self.on.capture_ms
    }
}

impl Pairer {
    /// A pairer that joins frames at most `max_gap` sequence numbers apart
    /// (older partners are too far in the past: the wearer moved).
    pub fn new(max_gap: u64) -> Self {
        Pairer {
            newest_on: None,
            newest_off: None,
            max_gap: max_gap.max(1),
        }
    }

    /// Takes a usable `frame` seen with the LEDs `on` (or off) by swapping
    /// buffers: `frame` receives the buffer of the frame it replaces (or an
    /// empty one), to be filled next. Returns the pair it completes, if any.
    pub fn push(&mut self, frame: &mut Frame, on: bool) -> Option<PairRef<'_>> {
        let slot = if on {
            &mut self.newest_on
        } else {
            &mut self.newest_off
        };
        match slot {
            Some(held) => std::mem::swap(held, frame),
            None => *slot = Some(std::mem::take(frame)),
        }
        let (on_frame, off_frame) = (self.newest_on.as_ref()?, self.newest_off.as_ref()?);
        let (newer, older) = if on {
            (on_frame, off_frame)
        } else {
            (off_frame, on_frame)
        };
        if newer.sequence <= older.sequence || newer.sequence - older.sequence > self.max_gap {
            return None;
        }
        Some(PairRef {
            on: on_frame,
            off: off_frame,
        })
    }

    /// The pair of the newest frames of both states (whether or not the
    /// last push completed it).
    pub fn newest(&self) -> Option<PairRef<'_>> {
        Some(PairRef {
            on: self.newest_on.as_ref()?,
            off: self.newest_off.as_ref()?,
        })
    }

    /// Forgets the held frames (after a gap in the stream).
    pub fn clear(&mut self) {
        self.newest_on = None;
        self.newest_off = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(sequence: u64) -> Frame {
        Frame {
            width: 2,
            height: 1,
            data: vec![sequence as u8; 2],
            sequence,
            timestamp_us: sequence * 33_333,
            capture_ms: 1000 + sequence * 33,
        }
    }

    #[test]
    fn alternating_frames_pair_with_their_predecessor() {
        let mut p = Pairer::new(3);
        let mut pairs = Vec::new();
        for seq in 0..6u64 {
            let mut f = frame(seq);
            if let Some(pair) = p.push(&mut f, seq % 2 == 0) {
                pairs.push((pair.on.sequence, pair.off.sequence, pair.sequence()));
            }
        }
        assert_eq!(
            pairs,
            vec![(0, 1, 1), (2, 1, 2), (2, 3, 3), (4, 3, 4), (4, 5, 5)]
        );
    }

    #[test]
    fn frames_of_one_state_in_a_row_pair_only_with_the_newest_other() {
        let mut p = Pairer::new(3);
        let mut f = frame(0);
        assert!(p.push(&mut f, true).is_none());
        let mut f = frame(1);
        assert!(p.push(&mut f, true).is_none());
        let mut f = frame(2);
        let pair = p.push(&mut f, false).expect("pair");
        assert_eq!((pair.on.sequence, pair.off.sequence), (1, 2));
        // The buffer handed back is the one replaced (frame 0's).
        let mut f = frame(3);
        assert!(p.push(&mut f, false).is_some());
        assert_eq!(
            f.sequence, 2,
            "the replaced off frame comes back as the spare"
        );
    }

    #[test]
    fn partners_too_far_back_are_not_paired() {
        let mut p = Pairer::new(2);
        let mut f = frame(0);
        assert!(p.push(&mut f, true).is_none());
        let mut f = frame(5);
        assert!(p.push(&mut f, false).is_none());
        let mut f = frame(6);
        assert!(p.push(&mut f, true).is_some());
    }
}
