//! Registered workers.

use crate::Store;
use crate::error::{Result, invalid};
use crate::types::*;

impl Store {
    /// Registers a worker by name (a known name keeps its id and gets the new
    /// description and `last_seen`); returns its id.
    pub async fn register_worker(&self, w: &WorkerInfo, now: i64) -> Result<i64> {
        if w.cores == Some(0) {
            return Err(invalid("register worker", "cores must be >= 1"));
        }
        sqlx::query_scalar(
            "INSERT INTO workers (name, registered_at, last_seen, cores, gpu, backend, version) \
             VALUES (?1, ?2, ?2, ?3, ?4, ?5, ?6) \
             ON CONFLICT (name) DO UPDATE SET last_seen = excluded.last_seen, cores = excluded.cores, \
             gpu = excluded.gpu, backend = excluded.backend, version = excluded.version RETURNING id",
        )
        .bind(&w.name)
        .bind(now)
        .bind(w.cores.map(i64::from))
        .bind(&w.gpu)
        .bind(&w.backend)
        .bind(&w.version)
        .fetch_one(&self.writer)
        .await
        .map_err(self.e())
    }

    /// A registered worker by id, if any.
    pub async fn worker(&self, id: i64) -> Result<Option<WorkerRow>> {
        let row = sqlx::query(
            "SELECT id, name, registered_at, last_seen, cores, gpu, backend, version FROM workers WHERE id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await
        .map_err(self.e())?;
        row.map(|r| {
            Ok(WorkerRow {
                id: self.get(&r, "id")?,
                info: WorkerInfo {
                    name: self.get(&r, "name")?,
                    cores: self.get::<Option<i64>>(&r, "cores")?.map(|c| c as u32),
                    gpu: self.get(&r, "gpu")?,
                    backend: self.get(&r, "backend")?,
                    version: self.get(&r, "version")?,
                },
                registered_at: self.get(&r, "registered_at")?,
                last_seen: self.get(&r, "last_seen")?,
            })
        })
        .transpose()
    }
}

impl Store {
    /// Every registered worker by name, with the results it delivered (`completed_by`) and
    /// the leases it holds now.
    pub async fn workers_overview(&self) -> Result<Vec<WorkerOverview>> {
        let rows = sqlx::query(
            "SELECT w.id, w.name, w.registered_at, w.last_seen, w.cores, w.gpu, w.backend, w.version, \
             (SELECT count(*) FROM candidates c WHERE c.completed_by = w.name) AS done \
             FROM workers w ORDER BY w.name",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        let leases = sqlx::query(
            "SELECT id, candidate_id, study_id, lease_owner, lease_expires_at FROM jobs \
             WHERE state = 'leased' ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(self.e())?;
        let mut held: std::collections::HashMap<String, Vec<LeaseInfo>> = Default::default();
        for r in &leases {
            let owner: String = self.get(r, "lease_owner")?;
            held.entry(owner).or_default().push(LeaseInfo {
                job: self.get(r, "id")?,
                candidate: self.get(r, "candidate_id")?,
                study: self.get(r, "study_id")?,
                expires_at: self.get(r, "lease_expires_at")?,
            });
        }
        rows.iter()
            .map(|r| {
                let name: String = self.get(r, "name")?;
                Ok(WorkerOverview {
                    leases: held.remove(&name).unwrap_or_default(),
                    jobs_done: self.get::<i64>(r, "done")? as u64,
                    worker: WorkerRow {
                        id: self.get(r, "id")?,
                        info: WorkerInfo {
                            name,
                            cores: self.get::<Option<i64>>(r, "cores")?.map(|c| c as u32),
                            gpu: self.get(r, "gpu")?,
                            backend: self.get(r, "backend")?,
                            version: self.get(r, "version")?,
                        },
                        registered_at: self.get(r, "registered_at")?,
                        last_seen: self.get(r, "last_seen")?,
                    },
                })
            })
            .collect()
    }
}
