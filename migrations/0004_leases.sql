-- FlyBy store, schema 4: leases that never drop a finished result.
--
-- Two counters instead of one: `attempt` stays the attempt number and the fencing token (+1 a
-- claim); `charged` counts the ended attempts that count against `max_attempts`. A hand-back,
-- a device fault and a lease that expired after a server restart are not charged, so
-- `attempt` may exceed `max_attempts`; an open job always has `charged < max_attempts`.
-- `last_owner` is the owner of attempt `attempt`, kept once its lease ends (a completion of a
-- requeued job that nobody claimed again is accepted from it). `boot_grace` marks a lease the
-- server extended at boot, whose expiry is not charged, until its holder heartbeats.
--
-- SQLite cannot drop 0001's CHECK (attempt <= max_attempts), so the table is rebuilt; no
-- table references jobs. Rows keep their ids. Existing jobs are charged what the old rule
-- counted: every claim so far, less the one a leased or done job still holds.

CREATE TABLE jobs_new (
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
    charged          INTEGER NOT NULL DEFAULT 0,
    last_owner       TEXT,
    boot_grace       INTEGER NOT NULL DEFAULT 0 CHECK (boot_grace IN (0, 1)),
    CHECK (charged >= 0 AND charged <= max_attempts),
    -- a lease exists exactly while the job is leased
    CHECK ((state = 'leased') = (lease_owner IS NOT NULL)),
    CHECK ((state = 'leased') = (lease_expires_at IS NOT NULL)),
    -- only a live lease has a boot grace
    CHECK (boot_grace = 0 OR state = 'leased')
);

INSERT INTO jobs_new (id, candidate_id, study_id, state, attempt, max_attempts, lease_owner,
                      lease_expires_at, last_error, payload_json, created_at, updated_at,
                      charged, last_owner, boot_grace)
SELECT id, candidate_id, study_id, state, attempt, max_attempts, lease_owner,
       lease_expires_at, last_error, payload_json, created_at, updated_at,
       CASE WHEN state IN ('leased', 'done') THEN MAX(attempt - 1, 0) ELSE attempt END,
       lease_owner, 0
FROM jobs;

DROP TABLE jobs;
ALTER TABLE jobs_new RENAME TO jobs;

-- 0001's jobs_open is not recreated (the claim walks the two partial indexes of 0002).
CREATE INDEX jobs_study_state ON jobs (study_id, state);
CREATE INDEX jobs_queued ON jobs (id) WHERE state = 'queued';
CREATE INDEX jobs_leased ON jobs (lease_expires_at) WHERE state = 'leased';

UPDATE app_meta SET schema_version = 4 WHERE id = 1;
