-- Floor plans: one image per floor of a building (PNG or SVG, checked by
-- the server before it is stored) with its placement on the floor; the
-- same table as the SQLite store's (server/src/store/sqlite.rs). Deleted
-- with the building.
CREATE TABLE plans (
    building TEXT NOT NULL REFERENCES buildings(id) ON DELETE CASCADE,
    floor TEXT NOT NULL,
    media_type TEXT NOT NULL,
    width_px DOUBLE PRECISION NOT NULL,
    height_px DOUBLE PRECISION NOT NULL,
    m_per_px DOUBLE PRECISION NOT NULL CHECK (m_per_px > 0),
    x_m DOUBLE PRECISION NOT NULL,
    y_m DOUBLE PRECISION NOT NULL,
    rotation_deg DOUBLE PRECISION NOT NULL,
    sha256 TEXT NOT NULL,
    created_ms BIGINT NOT NULL,
    body BYTEA NOT NULL,
    PRIMARY KEY (building, floor)
);
