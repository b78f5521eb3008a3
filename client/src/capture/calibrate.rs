//! Measures the LED timing ([`LedTiming`]) from the brightness jump of the
//! image: the LEDs are switched on and off in long blocks while every
//! frame's brightness (in linear light) is recorded; after each switch the
//! first frame at the new level gives the delay, and the frames between
//! the old and the new level are the ones exposed across the switch.

use std::time::Duration;

use crate::capture::schedule::LedTiming;
use crate::hw::{Camera, Frame, HwError, Led};

/// How the calibration runs.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// Frames each state is held (more than twice the longest delay
    /// expected: the new level is read half a block after the switch).
    pub block_frames: u32,
    /// On-off cycles measured.
    pub cycles: u32,
    /// The camera's encoding gamma (brightness is measured in linear light).
    pub gamma: f64,
    /// Smallest accepted brightness jump between LED off and on, as a share
    /// of full scale in linear light.
    pub min_jump: f64,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            block_frames: 8,
            cycles: 3,
            gamma: retroloc_core::camera::DEFAULT_GAMMA,
            min_jump: 0.002,
        }
    }
}

/// What the calibration measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The timing to run with.
    pub timing: LedTiming,
    /// Linear brightness jump between LED off and on (share of full scale).
    pub jump: f64,
    /// The latency from command to light, in µs, as an interval
    /// `[low, high]`, when the exposure time and the command times are
    /// known (a frame exposed across a switch pins it down).
    pub latency_us: Option<(f64, f64)>,
    /// Switches measured.
    pub switches: usize,
    /// The encoding gamma the brightness was measured through; the per-pair
    /// check reads frames through the same one.
    pub gamma: f64,
}

/// A calibration fault.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The camera or the LED failed.
    #[error(transparent)]
    Hardware(#[from] HwError),
    /// Switching the LEDs does not change the image enough.
    #[error(
        "switching the LEDs changes the image brightness by only {jump:.5} (need {min:.5}): are the LEDs wired and powered, and is the camera looking at the ceiling?"
    )]
    NoJump {
        /// The jump seen.
        jump: f64,
        /// The smallest accepted.
        min: f64,
    },
    /// The light did not settle within a block.
    #[error(
        "after a switch the image did not reach its new brightness within {block} frames: the LED latency is too long, or the light is unsteady"
    )]
    NoSettle {
        /// The block length.
        block: u32,
    },
}

/// One recorded frame.
#[derive(Debug, Clone, Copy)]
struct Sample {
    sequence: u64,
    start_us: u64,
    brightness: f64,
}

/// One issued switch.
#[derive(Debug, Clone, Copy)]
struct Switch {
    /// Arrival at which it was issued.
    sequence: u64,
    /// When it left the host, on the camera's clock, if known.
    at_us: Option<u64>,
}

/// Mean brightness of a frame in linear light, over every 4th pixel of
/// every 4th row.
pub fn linear_brightness(frame: &Frame, lut: &[f64; 256]) -> f64 {
    let w = frame.width as usize;
    if w == 0 {
        return 0.0;
    }
    let (mut sum, mut n) = (0.0, 0usize);
    for row in frame.data.chunks_exact(w).step_by(4) {
        for &v in row.iter().step_by(4) {
            sum += lut[usize::from(v)];
            n += 1;
        }
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// The linear value of each gray level.
pub(crate) fn gamma_lut(gamma: f64) -> [f64; 256] {
    let mut lut = [0.0; 256];
    for (i, l) in lut.iter_mut().enumerate() {
        *l = (i as f64 / 255.0).powf(gamma);
    }
    lut
}

/// Runs the calibration: `cycles` times off then on for `block_frames`
/// frames each, then analyses the brightness. `exposure` and
/// `command_clock` (the camera clock's time, µs, called right after each
/// command) are optional: with both, the latency is measured too.
pub fn calibrate(
    camera: &mut dyn Camera,
    led: &mut dyn Led,
    options: &CalibrateOptions,
    exposure: Option<Duration>,
    mut command_clock: Option<&mut dyn FnMut() -> u64>,
) -> Result<Calibration, CalibrateError> {
    let lut = gamma_lut(options.gamma);
    let block = u64::from(options.block_frames.max(3));
    let total = 2 * block * u64::from(options.cycles.max(1)) + block;
    let mut frame = Frame::default();
    let mut samples = Vec::with_capacity(total as usize);
    let mut switches = Vec::new();
    led.set(false)?;
    let mut first = None;
    loop {
        camera.next_frame(&mut frame)?;
        let base = *first.get_or_insert(frame.sequence);
        let k = frame.sequence - base;
        samples.push(Sample {
            sequence: frame.sequence,
            start_us: frame.timestamp_us,
            brightness: linear_brightness(&frame, &lut),
        });
        if k >= total {
            break;
        }
        // Off for the first block, then on / off alternately per block.
        let on = (k / block) % 2 == 1;
        if k % block == 0 && k > 0 {
            led.set(on)?;
            let at_us = command_clock.as_mut().map(|c| c());
            switches.push(Switch {
                sequence: frame.sequence,
                at_us,
            });
        }
    }
    led.set(false)?;
    analyse(&samples, &switches, block, options, exposure)
}

/// Delay and settle frames from the recorded brightness.
fn analyse(
    samples: &[Sample],
    switches: &[Switch],
    block: u64,
    options: &CalibrateOptions,
    exposure: Option<Duration>,
) -> Result<Calibration, CalibrateError> {
    let at = |seq: u64| samples.iter().find(|s| s.sequence == seq);
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    let mut jumps = Vec::new();
    let mut delay = 0u64;
    let mut earliest_change = u64::MAX;
    let mut latency: Option<(f64, f64)> = None;
    let mut measured = 0;
    for sw in switches {
        // The old level: the frame at whose arrival the command went out;
        // the new one: half a block later. Levels close in time keep the
        // wearer's motion (which changes the brightness too) out of them.
        let (Some(old), Some(new)) = (
            at(sw.sequence).map(|s| s.brightness),
            at(sw.sequence + block / 2 + 1).map(|s| s.brightness),
        ) else {
            continue;
        };
        let jump = new - old;
        jumps.push(jump.abs());
        if jump.abs() < options.min_jump {
            continue;
        }
        let share = |s: &Sample| ((s.brightness - old) / jump).clamp(0.0, 1.0);
        let mut full = None;
        let mut changed = None;
        for d in 1..=block {
            let Some(s) = at(sw.sequence + d) else {
                continue;
            };
            let f = share(s);
            if changed.is_none() && f > 0.2 {
                changed = Some(d);
            }
            if f >= 0.8 {
                full = Some(d);
                break;
            }
        }
        let Some(full) = full else {
            return Err(CalibrateError::NoSettle {
                block: block as u32,
            });
        };
        measured += 1;
        delay = delay.max(full);
        earliest_change = earliest_change.min(changed.unwrap_or(full));
        // Latency: the switch lies between the end of the last frame at the
        // old level and the start of the first at the new one; a partly lit
        // frame places it exactly.
        if let (Some(exposure), Some(cmd)) = (exposure, sw.at_us) {
            let e = exposure.as_secs_f64() * 1e6;
            let (Some(last_old), Some(first_new)) =
                (at(sw.sequence + full - 1), at(sw.sequence + full))
            else {
                continue;
            };
            let f = share(last_old);
            let bounds = if f > 0.2 && f < 0.8 {
                // Lit (on) or dark (off) for the last f of the exposure;
                // saturated pixels make the brightness a little non-linear
                // in the LED share, hence the margin of 15 % of it.
                let t = last_old.start_us as f64 + (1.0 - f) * e;
                (t - e * 0.15, t + e * 0.15)
            } else {
                (last_old.start_us as f64 + e, first_new.start_us as f64)
            };
            let (lo, hi) = ((bounds.0 - cmd as f64).max(0.0), bounds.1 - cmd as f64);
            // Intersect the switches' intervals; if jitter makes them
            // disjoint, keep their hull.
            latency = Some(match latency {
                None => (lo, hi),
                Some((a, b)) if a.max(lo) <= b.min(hi) => (a.max(lo), b.min(hi)),
                Some((a, b)) => (a.min(lo), b.max(hi)),
            });
        }
    }
    let jump = median(jumps).unwrap_or(0.0);
    if measured == 0 || jump < options.min_jump {
        return Err(CalibrateError::NoJump {
            jump,
            min: options.min_jump,
        });
    }
    let delay = delay.max(1);
    let settle = delay - earliest_change.min(delay);
    Ok(Calibration {
        timing: LedTiming {
            delay_frames: delay as u32,
            settle_frames: settle as u32,
        },
        jump,
        latency_us: latency,
        switches: measured,
        gamma: options.gamma,
    })
}
