-- FlyBy store, schema 8: racing within a generation (`[training] racing`).
--
-- A raced candidate's job is run once per rung: `jobs.rung` is the rung its current payload
-- trains (0 for every job before schema 8 and of a study that does not race). When a
-- generation's rung is finished, the orchestrator requeues the kept candidates' jobs with
-- the next rung in one transaction (`Store::advance_race`).
-- `candidates.rung` / `candidates.fidelity`: the rung of the stored result and its share of
-- the candidate's budget (NULL: a result of the whole budget in one job, or no result).
-- `rung_results`: each rung's result of each raced candidate, written once, in the
-- completion's transaction (exactly once per rung: the primary key).

ALTER TABLE jobs ADD COLUMN rung INTEGER NOT NULL DEFAULT 0 CHECK (rung >= 0);
ALTER TABLE candidates ADD COLUMN rung INTEGER CHECK (rung IS NULL OR rung >= 0);
ALTER TABLE candidates ADD COLUMN fidelity REAL
    CHECK (fidelity IS NULL OR (fidelity > 0 AND fidelity <= 1));

CREATE TABLE rung_results (
    candidate_id          INTEGER NOT NULL REFERENCES candidates (id) ON DELETE CASCADE,
    rung                  INTEGER NOT NULL CHECK (rung >= 0),
    fidelity              REAL    NOT NULL CHECK (fidelity > 0 AND fidelity <= 1),
    objectives_json       TEXT    NOT NULL,
    objective_stderr_json TEXT,
    metrics_summary_json  TEXT,
    env_steps             INTEGER CHECK (env_steps IS NULL OR env_steps >= 0),
    policy_sha256         TEXT    CHECK (policy_sha256 IS NULL OR length(policy_sha256) = 64),
    completed_by          TEXT,
    created_at            INTEGER NOT NULL,
    PRIMARY KEY (candidate_id, rung)
) WITHOUT ROWID;

UPDATE app_meta SET schema_version = 8 WHERE id = 1;
