//! When to switch the LEDs, and which LED state each frame saw.
//!
//! The host switches the LEDs when a frame arrives. The light follows after
//! the hardware's latency (serial line, driver, LED rise) while the camera
//! is already exposing the next frames, so a command issued at the arrival
//! of frame `k` first shows fully in frame `k + delay`, and the `settle`
//! frames before that one may have been exposed across the switch (partly
//! lit). The LEDs therefore hold each state for `settle + 1` frames, and a
//! frame is usable only if the commands of the `settle + 1` arrivals that
//! reach into its exposure all agree: with `settle = 0` every frame is
//! usable and the LEDs alternate every frame.

use std::collections::VecDeque;

/// LED timing in frames, as measured by [`crate::capture::calibrate()`] or
/// given by the user.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LedTiming {
    /// Frames from the arrival at which a command is issued to the first
    /// frame fully in the new state (at least 1).
    pub delay_frames: u32,
    /// Frames before that one which may be partly lit (exposed across the
    /// switch), and are discarded.
    pub settle_frames: u32,
}

impl LedTiming {
    /// Timing of a camera whose exposure ends well before the next frame
    /// starts and an LED that switches within that gap: every frame usable.
    pub const FAST: LedTiming = LedTiming {
        delay_frames: 1,
        settle_frames: 0,
    };

    /// Frames each LED state is held: `settle + 1`.
    pub fn block(&self) -> u64 {
        u64::from(self.settle_frames) + 1
    }
}

/// The LED commands issued so far, by frame sequence number, and the labels
/// they give to frames.
#[derive(Debug, Clone)]
pub struct LedSchedule {
    timing: LedTiming,
    /// `(sequence, commanded state)` of recent arrivals, oldest first.
    history: VecDeque<(u64, bool)>,
}

/// How many commands are remembered (far more than any delay).
const HISTORY: usize = 64;

impl LedSchedule {
    /// A schedule for `timing`.
    pub fn new(timing: LedTiming) -> Self {
        LedSchedule {
            timing: LedTiming {
                delay_frames: timing.delay_frames.max(1),
                settle_frames: timing.settle_frames,
            },
            history: VecDeque::with_capacity(HISTORY),
        }
    }

    /// The timing in use.
    pub fn timing(&self) -> LedTiming {
        self.timing
    }

    /// The state to command at the arrival of frame `sequence`: on for one
    /// block of `settle + 1` frames, off for the next, and so on.
    pub fn state_for(&self, sequence: u64) -> bool {
        (sequence / self.timing.block()) % 2 == 0
    }

    /// Records that `on` was commanded at the arrival of frame `sequence`.
    pub fn record(&mut self, sequence: u64, on: bool) {
        if self.history.back().is_some_and(|&(s, _)| s >= sequence) {
            // The camera restarted its counter: start over.
            self.history.clear();
        }
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back((sequence, on));
    }

    /// The state commanded last at or before the arrival of `sequence`
    /// (a lost frame's arrival issued no command: the state held). `None`
    /// when no command that early is remembered.
    fn commanded_at(&self, sequence: u64) -> Option<bool> {
        let first = self.history.front()?;
        if sequence < first.0 {
            return None;
        }
        self.history
            .iter()
            .rev()
            .find(|&&(s, _)| s <= sequence)
            .map(|&(_, on)| on)
    }

    /// The LED state frame `sequence` was exposed in, or `None` if it may
    /// have been exposed across a switch (or is too early to tell).
    pub fn label(&self, sequence: u64) -> Option<bool> {
        let delay = u64::from(self.timing.delay_frames);
        let first = sequence.checked_sub(delay)?;
        let state = self.commanded_at(first)?;
        let last = first + u64::from(self.timing.settle_frames);
        // Every arrival from `first` to `last` must have commanded `state`.
        let mut s = first + 1;
        while s <= last {
            if self.commanded_at(s)? != state {
                return None;
            }
            s += 1;
        }
        Some(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(timing: LedTiming, frames: u64) -> Vec<Option<bool>> {
        let mut s = LedSchedule::new(timing);
        (0..frames)
            .map(|seq| {
                let label = s.label(seq);
                s.record(seq, s.state_for(seq));
                label
            })
            .collect()
    }

    #[test]
    fn fast_timing_alternates_every_frame_and_uses_every_frame() {
        let labels = run(LedTiming::FAST, 8);
        assert_eq!(labels[0], None, "nothing commanded before the first frame");
        // Frame k shows the command issued at the arrival of frame k - 1.
        let expected: Vec<_> = (1..8).map(|k| Some((k - 1) % 2 == 0)).collect();
        assert_eq!(&labels[1..], &expected[..]);
    }

    #[test]
    fn one_settle_frame_holds_each_state_two_frames_and_drops_the_straddling_one() {
        let timing = LedTiming {
            delay_frames: 2,
            settle_frames: 1,
        };
        let labels = run(timing, 12);
        // Commands: on on off off on on ...; frame j is usable when the
        // commands at j-2 and j-1 agree.
        assert_eq!(
            labels,
            vec![
                None,
                None,
                Some(true),
                None,
                Some(false),
                None,
                Some(true),
                None,
                Some(false),
                None,
                Some(true),
                None
            ]
        );
    }

    #[test]
    fn a_lost_arrival_means_the_state_held() {
        let mut s = LedSchedule::new(LedTiming::FAST);
        s.record(0, true);
        s.record(1, false);
        // Frame 2 lost: no command at its arrival. Frame 3 saw the command
        // of arrival 2, which is the one of arrival 1 (held).
        s.record(3, true);
        assert_eq!(s.label(3), Some(false));
        assert_eq!(s.label(4), Some(true));
    }

    #[test]
    fn a_restarted_counter_starts_over() {
        let mut s = LedSchedule::new(LedTiming::FAST);
        s.record(10, true);
        s.record(11, false);
        s.record(0, true);
        assert_eq!(s.label(1), Some(true));
        assert_eq!(s.label(12), Some(true));
    }
}
