-- FlyBy store, schema 2: what the service knows of its workers.
--
-- A worker registers with its cores, GPU and training backend; `last_seen` is its last
-- registration (the server tracks liveness in memory). Lease owners (jobs.lease_owner) are
-- worker names.

ALTER TABLE workers ADD COLUMN cores INTEGER CHECK (cores IS NULL OR cores >= 1);
ALTER TABLE workers ADD COLUMN gpu TEXT;
ALTER TABLE workers ADD COLUMN backend TEXT CHECK (backend IS NULL OR backend IN ('cpu', 'gpu'));
ALTER TABLE workers ADD COLUMN version TEXT;

-- The claim's two probes, each a walk of a small index in id order: the lowest queued job,
-- else the lowest leased job whose lease expired (jobs_open's OR of states made SQLite scan
-- every job of each running study and sort them).
CREATE INDEX jobs_queued ON jobs (id) WHERE state = 'queued';
CREATE INDEX jobs_leased ON jobs (lease_expires_at) WHERE state = 'leased';

UPDATE app_meta SET schema_version = 2 WHERE id = 1;
