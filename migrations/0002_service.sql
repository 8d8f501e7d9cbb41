-- FlyBy store, schema 2: what the service knows of its workers.
--
-- A worker registers with its cores, GPU and training backend; `last_seen` moves on each
-- registration and each claim of a job. Lease owners (jobs.lease_owner) are worker names.

ALTER TABLE workers ADD COLUMN cores INTEGER CHECK (cores IS NULL OR cores >= 1);
ALTER TABLE workers ADD COLUMN gpu TEXT;
ALTER TABLE workers ADD COLUMN backend TEXT CHECK (backend IS NULL OR backend IN ('cpu', 'gpu'));
ALTER TABLE workers ADD COLUMN version TEXT;

UPDATE app_meta SET schema_version = 2 WHERE id = 1;
