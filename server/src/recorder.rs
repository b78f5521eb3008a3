//! A session's recording (docs/PROTOCOL.md, "Recordings"): one FORMATS.md
//! §8 line per observation, gathered in the session and stored in chunks by
//! a writer task of its own, so that a slow or lost store never holds the
//! session's fixes. The chunks go in order; one the store refuses is tried
//! again with a growing pause, the lines after it waiting in a bounded
//! queue. A recording that outgrows [`MAX_RECORDING_BYTES`], or whose
//! queue fills while the store is away, stops there and says so
//! (`truncated`); the session goes on either way.

use std::time::{Duration, Instant};

use retroloc_proto::DetectionRecord;
use retroloc_proto::DetectionsLine;
use retroloc_proto::wire::{
    MAX_RECORDING_BYTES, MAX_RECORDINGS_PER_BUILDING, RecordingInfo, recording_frame,
};
use tokio::sync::mpsc;

use crate::state::AppState;
use crate::store::{RecordingAppend, StoreError, now_ms, random_id};

/// Lines gathered before they are handed to the writer.
const CHUNK_BYTES: usize = 64 * 1024;
/// Lines gathered this long ago go on with the next line added.
const CHUNK_AGE: Duration = Duration::from_secs(2);
/// Chunks waiting for the store: 64 of 64 kB, 4 MB a recording.
const QUEUE_CHUNKS: usize = 64;
/// How long the writer tries one chunk before it gives the recording up.
const GIVE_UP_AFTER: Duration = Duration::from_secs(60);

/// The recording of one session.
#[derive(Debug)]
pub struct Recorder {
    id: String,
    lines: String,
    /// Observations gathered since the last hand-on.
    observations: u64,
    /// Lines added in all (a line's frame when its observation has no
    /// `seq`).
    count: u64,
    /// Bytes handed to the writer or gathered.
    bytes: u64,
    since: Instant,
    /// Lines were left out (the size limit, or a full queue): the
    /// recording takes no more.
    truncated: bool,
    writer: mpsc::Sender<RecordingAppend>,
}

impl Recorder {
    /// Starts the recording of session `session` of `user` in `building`:
    /// its row in the store, and its writer. `Conflict` when the building
    /// keeps [`MAX_RECORDINGS_PER_BUILDING`] already.
    pub async fn start(
        state: &AppState,
        building: &str,
        user: &str,
        session: &str,
    ) -> Result<Recorder, StoreError> {
        let kept = state.store().recordings(building.to_string()).await?.len();
        if kept >= MAX_RECORDINGS_PER_BUILDING {
            return Err(StoreError::Conflict(format!(
                "building \"{building}\" keeps {kept} recordings, the most it may; delete some"
            )));
        }
        let id = random_id("rec_");
        let now = now_ms();
        state
            .store()
            .create_recording(RecordingInfo {
                id: id.clone(),
                building: building.to_string(),
                user: user.to_string(),
                session: session.to_string(),
                started_ms: now,
                updated_ms: now,
                ended: false,
                truncated: false,
                observations: 0,
                bytes: 0,
            })
            .await?;
        let (tx, rx) = mpsc::channel(QUEUE_CHUNKS);
        tokio::spawn(write(state.clone(), building.to_string(), id.clone(), rx));
        Ok(Recorder {
            id,
            lines: String::new(),
            observations: 0,
            count: 0,
            bytes: 0,
            since: Instant::now(),
            truncated: false,
            writer: tx,
        })
    }

    /// The recording's ID.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Adds the line of observation `seq`: what it read.
    pub fn add(&mut self, seq: Option<u64>, capture_ms: u64, reads: Vec<DetectionRecord>) {
        if self.truncated {
            return;
        }
        let line = DetectionsLine {
            frame: recording_frame(seq.unwrap_or(self.count + 1)),
            detections: reads,
            rejected: Vec::new(),
            capture_ms: Some(capture_ms),
        };
        let Ok(text) = serde_json::to_string(&line) else {
            return;
        };
        if self.bytes + text.len() as u64 + 1 > MAX_RECORDING_BYTES {
            self.truncated = true;
            self.hand_on(false);
            return;
        }
        self.lines.push_str(&text);
        self.lines.push('\n');
        self.bytes += text.len() as u64 + 1;
        self.observations += 1;
        self.count += 1;
        if self.lines.len() >= CHUNK_BYTES || self.since.elapsed() >= CHUNK_AGE {
            self.hand_on(false);
        }
    }

    /// Hands what is gathered to the writer; a full queue (the store away
    /// for long) drops it and stops the recording.
    fn hand_on(&mut self, ended: bool) {
        let add = RecordingAppend {
            lines: std::mem::take(&mut self.lines),
            observations: std::mem::take(&mut self.observations),
            updated_ms: now_ms(),
            ended,
            truncated: self.truncated,
        };
        self.since = Instant::now();
        if let Err(e) = self.writer.try_send(add) {
            if !self.truncated {
                tracing::warn!(recording = %self.id, "the store is behind: the recording stops here");
            }
            self.truncated = true;
            if let mpsc::error::TrySendError::Full(mut add) = e {
                // The last word must reach the store: the flags, no lines.
                if ended {
                    add.lines.clear();
                    add.observations = 0;
                    add.truncated = true;
                    let writer = self.writer.clone();
                    tokio::spawn(async move {
                        let _ = writer.send(add).await;
                    });
                }
            }
        }
    }

    /// Ends the recording: the last lines and `ended` go to the writer,
    /// which stores them after those before.
    pub fn finish(mut self) {
        self.hand_on(true);
    }
}

/// Stores the chunks of recording `id` in order, each tried until the
/// store takes it or [`GIVE_UP_AFTER`] passes; held as a task of the
/// server's, so that a graceful shutdown waits for the last chunk.
async fn write(
    state: AppState,
    building: String,
    id: String,
    mut chunks: mpsc::Receiver<RecordingAppend>,
) {
    let _task = state.shutdown().task();
    let mut given_up = false;
    while let Some(mut add) = chunks.recv().await {
        if given_up {
            // Only the flags, once the store is back.
            add.lines.clear();
            add.observations = 0;
            add.truncated = true;
            if !add.ended {
                continue;
            }
        }
        let started = Instant::now();
        let mut pause = Duration::from_millis(100);
        loop {
            match state
                .store()
                .append_recording(building.clone(), id.clone(), add.clone())
                .await
            {
                Ok(()) => break,
                // The building or the recording was deleted: nothing to
                // keep.
                Err(StoreError::NotFound(_)) => return,
                Err(e) if started.elapsed() < GIVE_UP_AFTER => {
                    tracing::warn!(recording = %id, error = %e, "recording: storing lines failed; retrying");
                    tokio::time::sleep(pause).await;
                    pause = (pause * 2).min(Duration::from_secs(5));
                }
                Err(e) => {
                    tracing::error!(recording = %id, error = %e, "recording: the store refused lines for a minute; the recording stops here");
                    given_up = true;
                    break;
                }
            }
        }
    }
}
