//! One wearable: the capture loop on a thread of its own, feeding the
//! newest observation into the session's [`Outbox`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::capture::{
    CalibrateError, Calibration, CaptureError, CaptureLoop, CaptureStats, PairRef,
};
use crate::hw::{Camera, Led};
use crate::stream::observe::{ObservationBuilder, ObserveError, Outgoing};
use crate::stream::session::Outbox;

/// How a capture run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureReport {
    /// What the capture loop counted.
    pub stats: CaptureStats,
    /// How long it ran.
    pub elapsed: Duration,
    /// Recalibrations after a lost sync.
    pub recalibrations: u32,
    /// Observations that could not be built (detector or PNG faults).
    pub build_errors: u64,
}

impl CaptureReport {
    /// Pairs per second.
    pub fn pair_rate(&self) -> f64 {
        self.stats.pair_rate(self.elapsed)
    }
}

/// A capture fault that ended the run.
#[derive(Debug, thiserror::Error)]
pub enum WearableError {
    /// The capture loop failed.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// Recalibration failed.
    #[error("recalibration: {0}")]
    Calibrate(#[from] CalibrateError),
}

/// Recalibrates the devices after a lost sync.
pub type Recalibrate<C, L> =
    Box<dyn FnMut(&mut C, &mut L) -> Result<Calibration, CalibrateError> + Send>;

/// Captures pairs until `stop` is set or `duration` has passed, handing
/// each to `on_pair`, which says whether it could use it (a `false` is
/// counted in [`CaptureReport::build_errors`]). A lost LED sync is
/// recalibrated with `recalibrate` if given, else ends the run. The LEDs
/// are switched off at the end.
pub fn drive<C: Camera, L: Led>(
    capture: &mut CaptureLoop<C, L>,
    stop: &AtomicBool,
    duration: Option<Duration>,
    mut recalibrate: Option<Recalibrate<C, L>>,
    mut on_pair: impl FnMut(&PairRef<'_>) -> bool,
) -> Result<CaptureReport, WearableError> {
    let started = Instant::now();
    let mut recalibrations = 0;
    let mut build_errors = 0;
    let result = loop {
        if stop.load(Ordering::Relaxed) || duration.is_some_and(|d| started.elapsed() >= d) {
            break Ok(());
        }
        match capture.next_pair() {
            Ok(pair) => {
                if !on_pair(&pair) {
                    build_errors += 1;
                }
            }
            Err(CaptureError::LostSync(n)) => match recalibrate.as_mut() {
                Some(recalibrate) => {
                    let (camera, led) = capture.devices();
                    match recalibrate(camera, led) {
                        Ok(c) => {
                            recalibrations += 1;
                            capture.set_timing(c.timing, Some(&c));
                        }
                        Err(e) => break Err(WearableError::Calibrate(e)),
                    }
                }
                None => break Err(CaptureError::LostSync(n).into()),
            },
            Err(e) => break Err(e.into()),
        }
    };
    let _ = capture.led_off();
    result.map(|()| CaptureReport {
        stats: capture.stats().clone(),
        elapsed: started.elapsed(),
        recalibrations,
        build_errors,
    })
}

/// Captures pairs until `stop` is set or `duration` has passed, building
/// each pair's observation and putting it in `outbox` (newest wins);
/// `on_observation` sees each one first. A lost LED sync is recalibrated
/// with `recalibrate` if given, else ends the run. The outbox is closed at
/// the end.
pub fn capture<C: Camera, L: Led>(
    mut capture: CaptureLoop<C, L>,
    mut builder: ObservationBuilder,
    outbox: &Outbox,
    stop: &AtomicBool,
    duration: Option<Duration>,
    recalibrate: Option<Recalibrate<C, L>>,
    mut on_observation: impl FnMut(&Outgoing),
) -> Result<CaptureReport, WearableError> {
    let report = drive(
        &mut capture,
        stop,
        duration,
        recalibrate,
        |pair| match builder.build(pair) {
            Ok(observation) => {
                on_observation(&observation);
                outbox.put(observation);
                true
            }
            Err(ObserveError::Detect(_) | ObserveError::Png(_) | ObserveError::Thin(_)) => false,
        },
    );
    outbox.close();
    report
}

/// Runs [`capture`] on a new thread.
pub fn spawn_capture<C, L, F>(
    capture_loop: CaptureLoop<C, L>,
    builder: ObservationBuilder,
    outbox: Arc<Outbox>,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    recalibrate: Option<Recalibrate<C, L>>,
    on_observation: F,
) -> std::thread::JoinHandle<Result<CaptureReport, WearableError>>
where
    C: Camera + 'static,
    L: Led + 'static,
    F: FnMut(&Outgoing) + Send + 'static,
{
    std::thread::spawn(move || {
        capture(
            capture_loop,
            builder,
            &outbox,
            &stop,
            duration,
            recalibrate,
            on_observation,
        )
    })
}

/// Runs one wearable: the capture loop on its own thread feeding a
/// session with the server, until `stop` is set or `duration` has passed
/// (then the last answers are awaited). `on_observation` sees each
/// observation as it is built (capture thread); `on_event` each session
/// event (the caller's task).
#[allow(clippy::too_many_arguments)]
pub async fn run_wearable<C, L, F>(
    capture_loop: CaptureLoop<C, L>,
    builder: ObservationBuilder,
    session: &crate::stream::session::SessionConfig,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    recalibrate: Option<Recalibrate<C, L>>,
    on_observation: F,
    mut on_event: impl FnMut(crate::stream::session::SessionEvent),
) -> Result<(CaptureReport, crate::stream::session::SessionSummary), RunError>
where
    C: Camera + 'static,
    L: Led + 'static,
    F: FnMut(&Outgoing) + Send + 'static,
{
    let outbox = Arc::new(Outbox::default());
    let capture_thread = spawn_capture(
        capture_loop,
        builder,
        Arc::clone(&outbox),
        Arc::clone(&stop),
        duration,
        recalibrate,
        on_observation,
    );
    let (events_tx, mut events_rx) = tokio::sync::mpsc::unbounded_channel();
    let session_run = crate::stream::session::run(session, &outbox, &events_tx);
    tokio::pin!(session_run);
    let summary = loop {
        tokio::select! {
            result = &mut session_run => break result,
            Some(event) = events_rx.recv() => on_event(event),
        }
    };
    while let Ok(event) = events_rx.try_recv() {
        on_event(event);
    }
    // A refused session ends the capture too.
    stop.store(true, Ordering::Relaxed);
    outbox.close();
    let report = tokio::task::spawn_blocking(move || capture_thread.join())
        .await
        .map_err(|e| RunError::Thread(e.to_string()))?
        .map_err(|_| RunError::Thread("the capture thread panicked".into()))?;
    let summary = summary?;
    Ok((report?, summary))
}

/// Why a wearable run ended early.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The capture side failed.
    #[error("capture: {0}")]
    Capture(#[from] WearableError),
    /// The server refused the session.
    #[error(transparent)]
    Session(#[from] crate::stream::session::SessionError),
    /// The capture thread could not be joined.
    #[error("capture thread: {0}")]
    Thread(String),
}
