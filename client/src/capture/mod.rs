//! The capture side of the wearable: LED switching in step with the frames
//! ([`schedule`]), its calibration ([`mod@calibrate`]), overlapping pairing
//! ([`pairing`]), and the loop that ties them to a [`Camera`] and an
//! [`Led`] ([`CaptureLoop`]). A simulated camera and LED that behave like
//! the hardware are `retroloc-tools`' `sim_rig`.

pub mod calibrate;
pub mod pairing;
pub mod schedule;

use std::time::Duration;

pub use calibrate::{CalibrateError, CalibrateOptions, Calibration, calibrate};
pub use pairing::{PairRef, Pairer};
pub use schedule::{LedSchedule, LedTiming};

use crate::hw::{Camera, Frame, HwError, Led};

/// What the capture loop counted.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CaptureStats {
    /// Frames received.
    pub frames: u64,
    /// Frames the camera lost (gaps in its sequence numbers).
    pub lost: u64,
    /// Frames discarded because they may have been exposed across an LED
    /// switch.
    pub settle_discarded: u64,
    /// Pairs refused because the LED-on frame was not brighter than the
    /// LED-off frame as calibrated (the LED timing drifted).
    pub mislabeled: u64,
    /// Pairs delivered.
    pub pairs: u64,
    /// LED commands sent.
    pub led_commands: u64,
}

impl CaptureStats {
    /// Pairs per second over `elapsed`.
    pub fn pair_rate(&self, elapsed: Duration) -> f64 {
        let s = elapsed.as_secs_f64();
        if s > 0.0 { self.pairs as f64 / s } else { 0.0 }
    }
}

/// Frames further apart than this are not paired (the wearer moved).
const MAX_PAIR_GAP: u64 = 4;

/// Refused pairs in a row after which the LED timing is taken as lost.
const MAX_MISLABELED_IN_A_ROW: u32 = 15;

/// A fault of the capture loop.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The camera or the LED failed.
    #[error(transparent)]
    Hardware(#[from] HwError),
    /// Pair after pair, the LED-on frame was not the brighter one: the LED
    /// timing is no longer what was calibrated (recalibrate).
    #[error(
        "lost LED sync: {0} pairs in a row were not lit as scheduled (the LED latency changed, or the LEDs stopped); recalibrate"
    )]
    LostSync(u32),
}

/// Captures frames, switches the LEDs in step, and delivers pairs.
#[derive(Debug)]
pub struct CaptureLoop<C, L> {
    camera: C,
    led: L,
    schedule: LedSchedule,
    pairer: Pairer,
    spare: Frame,
    led_on: Option<bool>,
    last_sequence: Option<u64>,
    /// Calibrated brightness jump, for the per-pair check.
    jump: Option<f64>,
    mislabeled_in_a_row: u32,
    lut: Box<[f64; 256]>,
    stats: CaptureStats,
}

impl<C: Camera, L: Led> CaptureLoop<C, L> {
    /// A loop with the given LED timing; with `calibration` the brightness
    /// jump is also checked on every pair.
    pub fn new(camera: C, led: L, timing: LedTiming, calibration: Option<&Calibration>) -> Self {
        CaptureLoop {
            camera,
            led,
            schedule: LedSchedule::new(timing),
            pairer: Pairer::new(MAX_PAIR_GAP.max(2 * timing.block())),
            spare: Frame::default(),
            led_on: None,
            last_sequence: None,
            jump: calibration.map(|c| c.jump),
            mislabeled_in_a_row: 0,
            lut: Box::new(calibrate::gamma_lut(
                calibration.map_or(retroloc_core::camera::DEFAULT_GAMMA, |c| c.gamma),
            )),
            stats: CaptureStats::default(),
        }
    }

    /// Waits for the next pair. Frames that cannot be used are counted in
    /// [`CaptureLoop::stats`].
    pub fn next_pair(&mut self) -> Result<PairRef<'_>, CaptureError> {
        loop {
            self.camera.next_frame(&mut self.spare)?;
            let seq = self.spare.sequence;
            self.stats.frames += 1;
            match self.last_sequence {
                Some(last) if seq > last + 1 => self.stats.lost += seq - last - 1,
                Some(last) if seq <= last => self.pairer.clear(),
                _ => {}
            }
            self.last_sequence = Some(seq);
            // Which light this frame saw, then the command for the frames
            // to come.
            let label = self.schedule.label(seq);
            let want = self.schedule.state_for(seq);
            if self.led_on != Some(want) {
                self.led.set(want)?;
                self.led_on = Some(want);
                self.stats.led_commands += 1;
            }
            self.schedule.record(seq, want);
            let Some(on) = label else {
                self.stats.settle_discarded += 1;
                continue;
            };
            if self.pairer.push(&mut self.spare, on).is_none() {
                continue;
            }
            if !self.pair_is_lit_as_labelled() {
                self.stats.mislabeled += 1;
                self.mislabeled_in_a_row += 1;
                if self.mislabeled_in_a_row >= MAX_MISLABELED_IN_A_ROW {
                    self.mislabeled_in_a_row = 0;
                    self.pairer.clear();
                    return Err(CaptureError::LostSync(MAX_MISLABELED_IN_A_ROW));
                }
                continue;
            }
            self.mislabeled_in_a_row = 0;
            self.stats.pairs += 1;
            break;
        }
        // The push above completed a pair, so both frames are held.
        self.pairer
            .newest()
            .ok_or(CaptureError::Hardware(HwError::EndOfStream {
                device: "pairing".into(),
            }))
    }

    /// With a calibrated jump: whether the newest pair's LED-on frame is
    /// brighter than its LED-off frame by at least a third of it.
    fn pair_is_lit_as_labelled(&self) -> bool {
        let (Some(jump), Some(pair)) = (self.jump, self.pairer.newest()) else {
            return true;
        };
        let on = calibrate::linear_brightness(pair.on, &self.lut);
        let off = calibrate::linear_brightness(pair.off, &self.lut);
        on - off >= jump / 3.0
    }

    /// What was counted so far.
    pub fn stats(&self) -> &CaptureStats {
        &self.stats
    }

    /// Runs with a new timing (after a recalibration), keeping the counts.
    pub fn set_timing(&mut self, timing: LedTiming, calibration: Option<&Calibration>) {
        self.schedule = LedSchedule::new(timing);
        self.pairer = Pairer::new(MAX_PAIR_GAP.max(2 * timing.block()));
        if let Some(c) = calibration {
            self.jump = Some(c.jump);
            *self.lut = calibrate::gamma_lut(c.gamma);
        }
    }

    /// The camera and the LED, mutably (to recalibrate).
    pub fn devices(&mut self) -> (&mut C, &mut L) {
        (&mut self.camera, &mut self.led)
    }

    /// Switches the LEDs off (at the end of a run).
    pub fn led_off(&mut self) -> Result<(), HwError> {
        self.led.set(false)?;
        self.led_on = Some(false);
        Ok(())
    }
}
