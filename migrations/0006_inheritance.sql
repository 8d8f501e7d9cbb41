-- FlyBy store, schema 6: what a candidate's training started from, and what it cost.
--
-- `candidates.inherited_from` / `inherited_policy_sha256`: the candidate whose trained policy
-- this candidate's training starts from (a warm start chosen when its generation was bred;
-- the job's payload carries the same choice), and that policy file's SHA-256. NULL: trained
-- from scratch (and for every candidate before schema 6).
-- `candidates.env_steps`: environment steps its training used, over all its training seeds,
-- stored with its result. NULL before a result and before schema 6.

ALTER TABLE candidates ADD COLUMN inherited_from INTEGER REFERENCES candidates (id);
ALTER TABLE candidates ADD COLUMN inherited_policy_sha256 TEXT
    CHECK (inherited_policy_sha256 IS NULL OR length(inherited_policy_sha256) = 64);
ALTER TABLE candidates ADD COLUMN env_steps INTEGER CHECK (env_steps IS NULL OR env_steps >= 0);

UPDATE app_meta SET schema_version = 6 WHERE id = 1;
