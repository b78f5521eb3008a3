-- The first schema of the PostgreSQL store: the same three tables as the
-- embedded SQLite store (server/src/store/sqlite.rs).
CREATE TABLE buildings (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    camera TEXT,
    created_ms BIGINT NOT NULL
);

CREATE TABLE maps (
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    version BIGINT NOT NULL CHECK (version > 0),
    created_ms BIGINT NOT NULL,
    body TEXT NOT NULL,
    PRIMARY KEY (building, version)
);

CREATE TABLE tokens (
    id TEXT PRIMARY KEY,
    hash TEXT NOT NULL UNIQUE,
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    role TEXT NOT NULL,
    label TEXT NOT NULL,
    created_ms BIGINT NOT NULL
);

CREATE INDEX tokens_by_building ON tokens (building, created_ms, id);
