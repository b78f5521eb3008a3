-- Session recordings: per building, what a session read, pair by pair
-- (FORMATS.md §8 lines), stored in chunks as the session goes; the same
-- tables as the SQLite store's (server/src/store/sqlite.rs). Deleted with
-- the building.
CREATE TABLE recordings (
    id TEXT PRIMARY KEY,
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    user_id TEXT NOT NULL,
    session TEXT NOT NULL,
    started_ms BIGINT NOT NULL,
    updated_ms BIGINT NOT NULL,
    ended BOOLEAN NOT NULL DEFAULT FALSE,
    truncated BOOLEAN NOT NULL DEFAULT FALSE,
    observations BIGINT NOT NULL DEFAULT 0,
    bytes BIGINT NOT NULL DEFAULT 0
);
CREATE INDEX recordings_building ON recordings (building);
CREATE TABLE recording_chunks (
    recording TEXT NOT NULL REFERENCES recordings(id) ON DELETE CASCADE,
    seq BIGINT NOT NULL,
    lines TEXT NOT NULL,
    PRIMARY KEY (recording, seq)
);
