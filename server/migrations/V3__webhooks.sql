-- Webhooks: per building, a URL, the event kinds it gets and the secret
-- the deliveries are signed with (kept, not hashed: the server signs with
-- it); the same table as the SQLite store's (server/src/store/sqlite.rs).
-- Deleted with the building.
CREATE TABLE webhooks (
    id TEXT PRIMARY KEY,
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    url TEXT NOT NULL,
    events TEXT NOT NULL,
    secret TEXT NOT NULL,
    created_ms BIGINT NOT NULL
);
CREATE INDEX webhooks_building ON webhooks (building);
