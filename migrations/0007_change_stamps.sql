-- FlyBy store, schema 7: indexes for the change stamp live pages poll each second
-- (`Store::change_stamp`): the newest update of a study's candidates and of its jobs is an
-- index lookup, not a scan of the study's rows.

CREATE INDEX candidates_study_updated ON candidates (study_id, updated_at);
CREATE INDEX jobs_study_updated ON jobs (study_id, updated_at);

UPDATE app_meta SET schema_version = 7 WHERE id = 1;
