-- FlyBy store, schema 5: who holds a lease, who produced a result, who owns a study.
--
-- `jobs.lease_token_sha256`: the SHA-256 (hex) of the unguessable token the server handed out
-- with the job's latest claim. A remote worker must present the token with every heartbeat,
-- completion and failure of that attempt; the digest is kept after the lease ends (as
-- `last_owner` is), so a late completion of a requeued, unclaimed job still proves itself.
-- NULL for a local runner's claims and for jobs claimed before schema 5.
-- `candidates.completed_by` / `worker_version`: the worker (its registered name, or `local`)
-- and its version that delivered the stored result; NULL before schema 5.
-- `studies.owner`: the name of the user token that submitted the study (`local` for a
-- study run by the CLI); NULL before schema 5 (only an admin sees those remotely).

ALTER TABLE jobs ADD COLUMN lease_token_sha256 TEXT
    CHECK (lease_token_sha256 IS NULL OR length(lease_token_sha256) = 64);
ALTER TABLE candidates ADD COLUMN completed_by TEXT;
ALTER TABLE candidates ADD COLUMN worker_version TEXT;
ALTER TABLE studies ADD COLUMN owner TEXT;
CREATE INDEX studies_owner ON studies (owner, id);

UPDATE app_meta SET schema_version = 5 WHERE id = 1;
