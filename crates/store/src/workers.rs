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
