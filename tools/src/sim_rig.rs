//! A simulated camera and LED driver on `retroloc-sim` that behave like the
//! hardware: frames come at the camera's rate with jitter, each exposure
//! integrates the LED light that was on during it, and the light follows a
//! command after the driver's latency. A frame exposed across a switch is
//! partly lit, exactly as a real one.
//!
//! The poses of the walk are rendered once into light layers
//! ([`retroloc_sim::PoseLayers`]); each frame is then one weighted sum of
//! them (LED share, flicker) plus fresh sensor noise, fast enough for a
//! live 30 frames/s stream. Past the rendered poses the walk goes back and
//! forth over them.
//!
//! Time runs either on the wall clock ([`Pacing::RealTime`], for the demo
//! and rate measurements) or on a virtual clock that jumps to each frame's
//! arrival ([`Pacing::Virtual`], deterministic, as fast as the host goes).

use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use retroloc_sim::{ExposeScratch, LiveLight, PoseLayers, RayTable, Scene};

use retroloc_client::capture::{CalibrateError, CalibrateOptions, Calibration, calibrate};
use retroloc_client::hw::{Camera, Frame, HwError, Led};

/// How the simulated clock runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Frames arrive on the wall clock at the camera's rate; a slow reader
    /// loses frames, as with a real driver.
    RealTime,
    /// Time jumps to each frame's arrival; the LED command issued after a
    /// frame is stamped `host_delay` after that arrival.
    Virtual,
}

/// The simulated camera's and LED driver's timing.
#[derive(Debug, Clone, PartialEq)]
pub struct RigTiming {
    /// Frames per second.
    pub fps: f64,
    /// Exposure time of a frame.
    pub exposure: Duration,
    /// From the end of the exposure to the frame's arrival at the host
    /// (readout and transfer).
    pub readout: Duration,
    /// From an LED command leaving the host to the light switching.
    pub led_latency: Duration,
    /// Standard deviation of the frames' start times around the nominal.
    pub jitter: Duration,
    /// Virtual pacing: from a frame's arrival to the LED command.
    pub host_delay: Duration,
}

impl Default for RigTiming {
    /// A 30 frames/s global-shutter camera with an 8 ms exposure and a 10
    /// ms readout, and a serial LED driver that switches in 4 ms.
    fn default() -> Self {
        RigTiming {
            fps: 30.0,
            exposure: Duration::from_millis(8),
            readout: Duration::from_millis(10),
            led_latency: Duration::from_millis(4),
            jitter: Duration::from_micros(200),
            host_delay: Duration::from_micros(500),
        }
    }
}

/// Renders the light layers of the first `poses` poses of the scene's
/// trajectory, calling `progress` after each.
pub fn render_walk(
    scene: &Scene,
    poses: usize,
    seed: u64,
    mut progress: impl FnMut(usize),
) -> Result<Vec<PoseLayers>, retroloc_sim::SimError> {
    let table = RayTable::shared(&scene.camera, scene.conditions.supersampling);
    (0..poses.max(1))
        .map(|i| {
            let layers = scene.render_layers_with(&table, i, seed);
            progress(i + 1);
            layers
        })
        .collect()
}

/// State shared by the camera and the LED driver.
#[derive(Debug)]
struct Shared {
    /// The virtual clock (virtual pacing), µs since the start.
    now_us: u64,
    /// Times (µs since the start) at which the light switched, and to what,
    /// oldest first; the light is off before the first.
    switches: Vec<(u64, bool)>,
}

/// A simulated camera and LED driver sharing one clock: build one, then
/// take its [`SimCamera`] and [`SimLed`].
#[derive(Debug)]
pub struct SimRig {
    scene: Arc<Scene>,
    poses: Arc<Vec<PoseLayers>>,
    timing: RigTiming,
    pacing: Pacing,
    seed: u64,
}

impl SimRig {
    /// A rig that films `poses` (rendered from `scene` by [`render_walk`]).
    pub fn new(
        scene: Arc<Scene>,
        poses: Arc<Vec<PoseLayers>>,
        timing: RigTiming,
        pacing: Pacing,
        seed: u64,
    ) -> Self {
        SimRig {
            scene,
            poses,
            timing,
            pacing,
            seed,
        }
    }

    /// The camera and the LED driver, on a clock that starts now.
    pub fn start(self) -> (SimCamera, SimLed) {
        let shared = Arc::new(Mutex::new(Shared {
            now_us: 0,
            switches: Vec::new(),
        }));
        let start = Instant::now();
        let epoch_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64);
        let led = SimLed {
            shared: Arc::clone(&shared),
            latency_us: self.timing.led_latency.as_micros() as u64,
            host_delay_us: self.timing.host_delay.as_micros() as u64,
            pacing: self.pacing,
            start,
        };
        let jitter_us = self.timing.jitter.as_secs_f64() * 1e6;
        let camera = SimCamera {
            walk: SimWalk { poses: self.poses },
            scene: self.scene,
            shared,
            interval_us: 1e6 / self.timing.fps.max(0.1),
            exposure_us: self.timing.exposure.as_micros() as u64,
            readout_us: self.timing.readout.as_micros() as u64,
            jitter: Normal::new(0.0, jitter_us.max(0.0)).ok(),
            pacing: self.pacing,
            start,
            epoch_ms,
            next: 0,
            rng: ChaCha8Rng::seed_from_u64(self.seed),
            seed: self.seed,
            scratch: ExposeScratch::default(),
        };
        (camera, led)
    }
}

/// Which rendered pose a frame shows, and its truth.
#[derive(Debug, Clone)]
pub struct SimWalk {
    poses: Arc<Vec<PoseLayers>>,
}

impl SimWalk {
    /// The rendered pose of frame `sequence`. The walk goes back and forth
    /// over the rendered poses, easing in and out at each end (a cosine in
    /// time, at full speed — one pose a frame — in the middle) so that the
    /// turn is one a person could make, not an instant reversal.
    pub fn pose_of(&self, sequence: u64) -> &PoseLayers {
        &self.poses[walk_index(sequence, self.poses.len())]
    }
}

/// Frames of one pass over `n` poses: half a cosine period whose peak
/// speed is one pose a frame.
fn pass_frames(n: usize) -> f64 {
    (n.saturating_sub(1) as f64 * std::f64::consts::FRAC_PI_2).max(1.0)
}

/// The pose index of frame `sequence` on a walk over `n` poses.
fn walk_index(sequence: u64, n: usize) -> usize {
    if n <= 1 {
        return 0;
    }
    let phase = std::f64::consts::PI * sequence as f64 / pass_frames(n);
    let u = (n - 1) as f64 * (1.0 - phase.cos()) / 2.0;
    (u.round() as usize).min(n - 1)
}

/// Poses to render for a walk of one pass end to end in `frames` frames.
pub fn poses_for_pass(frames: f64) -> usize {
    (frames / std::f64::consts::FRAC_PI_2).ceil() as usize + 1
}

/// The simulated camera.
#[derive(Debug)]
pub struct SimCamera {
    walk: SimWalk,
    scene: Arc<Scene>,
    shared: Arc<Mutex<Shared>>,
    interval_us: f64,
    exposure_us: u64,
    readout_us: u64,
    jitter: Option<Normal<f64>>,
    pacing: Pacing,
    start: Instant,
    epoch_ms: u64,
    next: u64,
    rng: ChaCha8Rng,
    seed: u64,
    scratch: ExposeScratch,
}

impl SimCamera {
    /// The walk this camera films: which pose (and truth) each frame shows.
    pub fn walk(&self) -> SimWalk {
        self.walk.clone()
    }

    /// The exposure time.
    pub fn exposure(&self) -> Duration {
        Duration::from_micros(self.exposure_us)
    }

    /// Start of frame `k`'s exposure, µs since the start.
    fn start_us(&mut self, k: u64) -> u64 {
        let jitter = self.jitter.map_or(0.0, |n| n.sample(&mut self.rng));
        (k as f64 * self.interval_us + jitter).max(0.0) as u64
    }
}

fn lock(m: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Share of `[from, to)` during which the light was on, from its switches.
fn lit_share(switches: &[(u64, bool)], from: u64, to: u64) -> f64 {
    if to <= from {
        return 0.0;
    }
    let mut lit = 0u64;
    let mut state = false;
    let mut since = from;
    for &(t, on) in switches {
        if t >= to {
            break;
        }
        if t > since {
            if state {
                lit += t - since;
            }
            since = t;
        }
        state = on;
    }
    if state {
        lit += to - since;
    }
    lit as f64 / (to - from) as f64
}

impl Camera for SimCamera {
    fn size(&self) -> (u32, u32) {
        (self.scene.camera.width, self.scene.camera.height)
    }

    fn frame_interval(&self) -> Duration {
        Duration::from_secs_f64(self.interval_us / 1e6)
    }

    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), HwError> {
        let mut k = self.next;
        let mut start_us = self.start_us(k);
        let lag_us = self.exposure_us + self.readout_us;
        let delivery = move |s: u64| s + lag_us;
        if self.pacing == Pacing::RealTime {
            let now = self.start.elapsed().as_micros() as u64;
            // A reader more than a frame late loses the frames it missed:
            // the driver delivers the newest completed one.
            while delivery(start_us) + self.interval_us as u64 <= now {
                k += 1;
                start_us = self.start_us(k);
            }
            // The light of the exposure is known once it has ended; the
            // frame is rendered during the readout.
            let end = start_us + self.exposure_us;
            if end > now {
                std::thread::sleep(Duration::from_micros(end - now));
            }
        }
        let end_us = start_us + self.exposure_us;
        let share = {
            let mut shared = lock(&self.shared);
            if self.pacing == Pacing::Virtual {
                shared.now_us = delivery(start_us);
            }
            let share = lit_share(&shared.switches, start_us, end_us);
            // Switches long past no longer matter.
            let keep_from = shared
                .switches
                .iter()
                .rposition(|&(t, _)| t <= start_us)
                .unwrap_or(0);
            shared.switches.drain(..keep_from);
            share
        };
        let light = LiveLight::with_flicker(&self.scene, share, &mut self.rng);
        let pose = self.walk.pose_of(k);
        frame.resize(pose.width, pose.height);
        pose.expose_into(
            &self.scene.conditions.sensor,
            &light,
            self.seed ^ (k.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
            &mut self.scratch,
            &mut frame.data,
        );
        frame.sequence = k;
        frame.timestamp_us = start_us;
        frame.capture_ms = self.epoch_ms + start_us / 1000;
        self.next = k + 1;
        if self.pacing == Pacing::RealTime {
            let (now, due) = (self.start.elapsed().as_micros() as u64, delivery(start_us));
            if due > now {
                std::thread::sleep(Duration::from_micros(due - now));
            }
        }
        Ok(())
    }
}

/// The simulated LED driver.
#[derive(Debug)]
pub struct SimLed {
    shared: Arc<Mutex<Shared>>,
    latency_us: u64,
    host_delay_us: u64,
    pacing: Pacing,
    start: Instant,
}

impl Led for SimLed {
    fn set(&mut self, on: bool) -> Result<(), HwError> {
        let now = self.clock().now_us();
        let mut shared = lock(&self.shared);
        let at = now + self.latency_us;
        // Commands are issued in time order, so their switches are too.
        shared.switches.push((at, on));
        Ok(())
    }
}

impl SimLed {
    /// The clock this driver stamps its commands with.
    pub fn clock(&self) -> RigClock {
        RigClock {
            shared: Arc::clone(&self.shared),
            host_delay_us: self.host_delay_us,
            pacing: self.pacing,
            start: self.start,
        }
    }
}

/// The rig's clock as the LED driver reads it: the time a command issued
/// now leaves the host, µs on the frames' clock.
#[derive(Debug, Clone)]
pub struct RigClock {
    shared: Arc<Mutex<Shared>>,
    host_delay_us: u64,
    pacing: Pacing,
    start: Instant,
}

impl RigClock {
    /// Now, µs since the rig started.
    pub fn now_us(&self) -> u64 {
        match self.pacing {
            Pacing::RealTime => self.start.elapsed().as_micros() as u64,
            Pacing::Virtual => lock(&self.shared).now_us + self.host_delay_us,
        }
    }
}

/// Calibrates the LED timing of a simulated rig with its exposure and its
/// clock, so the latency is measured too (the loop every wearable runs
/// before streaming).
pub fn calibrate_rig(
    camera: &mut SimCamera,
    led: &mut SimLed,
) -> Result<Calibration, CalibrateError> {
    let exposure = camera.exposure();
    let clock = led.clock();
    let mut command_clock = move || clock.now_us();
    calibrate(
        camera,
        led,
        &CalibrateOptions::default(),
        Some(exposure),
        Some(&mut command_clock),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_walk_eases_into_its_turns() {
        let n = 11;
        let idx: Vec<usize> = (0..40).map(|k| walk_index(k, n)).collect();
        assert_eq!(idx[0], 0);
        // Never more than one pose a frame, and the ends are reached.
        for w in idx.windows(2) {
            assert!(w[0].abs_diff(w[1]) <= 1, "{idx:?}");
        }
        assert!(idx.contains(&(n - 1)));
        let pass = pass_frames(n).round() as usize;
        assert_eq!(idx[pass], n - 1);
        assert_eq!(idx[2 * pass], 0);
        assert_eq!(walk_index(5, 1), 0);
        assert!(poses_for_pass(pass_frames(n)) >= n);
    }

    #[test]
    fn lit_share_integrates_the_switches() {
        let s = [(100, true), (150, false), (300, true)];
        assert_eq!(lit_share(&s, 0, 100), 0.0);
        assert_eq!(lit_share(&s, 100, 150), 1.0);
        assert!((lit_share(&s, 125, 175) - 0.5).abs() < 1e-12);
        assert!((lit_share(&s, 250, 350) - 0.5).abs() < 1e-12);
        assert_eq!(lit_share(&s, 400, 500), 1.0);
        assert_eq!(lit_share(&[], 0, 10), 0.0);
    }
}
