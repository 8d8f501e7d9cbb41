-- FlyBy store, schema 1.
--
-- Conventions (crates/store/src/lib.rs has the full list):
-- * times are INTEGER unix milliseconds, always passed in by the caller;
-- * u64 values (study seed, optimizer candidate id) are stored as the i64 with
--   the same bit pattern (seeds above i64::MAX are negative here);
-- * *_json columns hold JSON text exactly as the caller serialised it (never
--   re-encoded by SQL), checked with json_valid;
-- * every status column has a CHECK listing its states;
-- * each migration sets app_meta.schema_version to its own version, inside the
--   transaction that sqlx runs it in.

CREATE TABLE app_meta (
    id             INTEGER PRIMARY KEY CHECK (id = 1),
    application    TEXT    NOT NULL CHECK (application = 'flyby'),
    schema_version INTEGER NOT NULL CHECK (schema_version >= 1),
    created_at     INTEGER NOT NULL
);
INSERT INTO app_meta (id, application, schema_version, created_at)
VALUES (1, 'flyby', 1, CAST(strftime('%s', 'now') AS INTEGER) * 1000);

CREATE TABLE studies (
    id                   INTEGER PRIMARY KEY,
    name                 TEXT    NOT NULL,
    config_toml          TEXT    NOT NULL,
    config_json          TEXT    NOT NULL CHECK (json_valid(config_json)),
    seed                 INTEGER NOT NULL,
    population           INTEGER NOT NULL CHECK (population >= 1),
    generations          INTEGER NOT NULL CHECK (generations >= 0),
    status               TEXT    NOT NULL DEFAULT 'running'
                         CHECK (status IN ('running', 'completed', 'failed', 'cancelled')),
    failure_reason       TEXT,
    reference_point_json TEXT    CHECK (reference_point_json IS NULL OR json_valid(reference_point_json)),
    optimizer_state_json TEXT    NOT NULL CHECK (json_valid(optimizer_state_json)),
    created_at           INTEGER NOT NULL,
    updated_at           INTEGER NOT NULL
);
CREATE INDEX studies_status ON studies (status);

CREATE TABLE generations (
    study_id     INTEGER NOT NULL REFERENCES studies (id) ON DELETE CASCADE,
    idx          INTEGER NOT NULL CHECK (idx >= 0),
    status       TEXT    NOT NULL DEFAULT 'running' CHECK (status IN ('running', 'completed')),
    hypervolume  REAL,
    candidates   INTEGER NOT NULL CHECK (candidates >= 0),
    started_at   INTEGER NOT NULL,
    completed_at INTEGER,
    PRIMARY KEY (study_id, idx),
    CHECK ((status = 'completed') = (completed_at IS NOT NULL))
) WITHOUT ROWID;

CREATE TABLE policies (
    id           INTEGER PRIMARY KEY,
    candidate_id INTEGER NOT NULL UNIQUE REFERENCES candidates (id) ON DELETE CASCADE,
    sha256       TEXT    NOT NULL CHECK (length(sha256) = 64),
    bytes        BLOB    NOT NULL,
    created_at   INTEGER NOT NULL
);

CREATE TABLE candidates (
    id                   INTEGER PRIMARY KEY,
    study_id             INTEGER NOT NULL REFERENCES studies (id) ON DELETE CASCADE,
    generation           INTEGER NOT NULL,
    evo_id               INTEGER NOT NULL,
    genome_json          TEXT    NOT NULL CHECK (json_valid(genome_json)),
    vehicle_json         TEXT    CHECK (vehicle_json IS NULL OR json_valid(vehicle_json)),
    objectives_json      TEXT    CHECK (objectives_json IS NULL OR json_valid(objectives_json)),
    margins_json         TEXT    CHECK (margins_json IS NULL OR json_valid(margins_json)),
    metrics_summary_json TEXT    CHECK (metrics_summary_json IS NULL OR json_valid(metrics_summary_json)),
    rank                 INTEGER CHECK (rank IS NULL OR rank >= 0),
    crowding             REAL,
    status               TEXT    NOT NULL
                         CHECK (status IN ('queued', 'running', 'evaluated', 'infeasible', 'failed', 'cancelled')),
    failure_reason       TEXT,
    policy_id            INTEGER REFERENCES policies (id),
    created_at           INTEGER NOT NULL,
    updated_at           INTEGER NOT NULL,
    UNIQUE (study_id, evo_id),
    FOREIGN KEY (study_id, generation) REFERENCES generations (study_id, idx) ON DELETE CASCADE,
    CHECK (status <> 'evaluated' OR objectives_json IS NOT NULL)
);
CREATE INDEX candidates_study_generation ON candidates (study_id, generation);
CREATE INDEX candidates_study_status ON candidates (study_id, status);

CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY,
    candidate_id     INTEGER NOT NULL UNIQUE REFERENCES candidates (id) ON DELETE CASCADE,
    study_id         INTEGER NOT NULL REFERENCES studies (id) ON DELETE CASCADE,
    state            TEXT    NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'leased', 'done', 'failed', 'cancelled')),
    attempt          INTEGER NOT NULL DEFAULT 0 CHECK (attempt >= 0),
    max_attempts     INTEGER NOT NULL CHECK (max_attempts >= 1),
    lease_owner      TEXT,
    lease_expires_at INTEGER,
    last_error       TEXT,
    payload_json     TEXT    NOT NULL CHECK (json_valid(payload_json)),
    created_at       INTEGER NOT NULL,
    updated_at       INTEGER NOT NULL,
    CHECK (attempt <= max_attempts),
    -- a lease exists exactly while the job is leased
    CHECK ((state = 'leased') = (lease_owner IS NOT NULL)),
    CHECK ((state = 'leased') = (lease_expires_at IS NOT NULL))
);
-- the claim scans open jobs in id order
CREATE INDEX jobs_open ON jobs (state, id) WHERE state IN ('queued', 'leased');
CREATE INDEX jobs_study_state ON jobs (study_id, state);

CREATE TABLE training_metrics (
    candidate_id INTEGER NOT NULL REFERENCES candidates (id) ON DELETE CASCADE,
    seq          INTEGER NOT NULL CHECK (seq >= 0),
    json         TEXT    NOT NULL CHECK (json_valid(json)),
    PRIMARY KEY (candidate_id, seq)
) WITHOUT ROWID;

CREATE TABLE rotor_tables (
    hash       TEXT    PRIMARY KEY,
    bytes      BLOB    NOT NULL,
    created_at INTEGER NOT NULL
);

CREATE TABLE workers (
    id            INTEGER PRIMARY KEY,
    name          TEXT    NOT NULL UNIQUE,
    registered_at INTEGER NOT NULL,
    last_seen     INTEGER NOT NULL
);
