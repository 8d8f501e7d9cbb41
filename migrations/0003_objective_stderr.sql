-- FlyBy store, schema 3: each stored objective's standard error over the evaluation
-- episodes, `{name: f64}` with the same keys as objectives_json (0 for objectives computed
-- from the vehicle alone). NULL for candidates evaluated before schema 3.

ALTER TABLE candidates ADD COLUMN objective_stderr_json TEXT
    CHECK (objective_stderr_json IS NULL OR json_valid(objective_stderr_json));

UPDATE app_meta SET schema_version = 3 WHERE id = 1;
