//! Durable job state in redb.
//!
//! Schema (file `<state>/state.redb`):
//! - `meta`: `&str -> u64` — `schema_version`, `next_job_id`, `next_lease_id`.
//! - `jobs`: `u64 -> &[u8]` — job id to the JSON of [`JobRecord`].
//! - `shards`: `(u64, u32) -> &[u8]` — (job id, shard index) to the JSON of [`ShardRecord`] (state,
//!   attempts, last error, current lease, digest and counters of the accepted completion).
//!
//! Every write is one transaction committed with `Durability::Immediate` before any reply depending on it
//! is sent.

use crate::state::{Dirty, JobRecord, Meta, ShardRecord, State};
use crate::CoordinatorError;
use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use std::collections::BTreeSet;
use std::path::Path;

const META: TableDefinition<&str, u64> = TableDefinition::new("meta");
const JOBS: TableDefinition<u64, &[u8]> = TableDefinition::new("jobs");
const SHARDS: TableDefinition<(u64, u32), &[u8]> = TableDefinition::new("shards");
const SCHEMA_VERSION: u64 = 1;

/// The redb database holding the coordinator's state.
pub struct Store {
    db: Database,
}

fn db_err(e: impl std::fmt::Display) -> CoordinatorError {
    CoordinatorError::Store(e.to_string())
}

impl Store {
    /// Opens (or creates) `<dir>/state.redb`.
    pub fn open(dir: &Path) -> Result<Store, CoordinatorError> {
        std::fs::create_dir_all(dir).map_err(|e| CoordinatorError::Io(format!("create {}: {e}", dir.display())))?;
        let db = Database::create(dir.join("state.redb")).map_err(db_err)?;
        let txn = db.begin_write().map_err(db_err)?;
        {
            let mut meta = txn.open_table(META).map_err(db_err)?;
            let version = meta.get("schema_version").map_err(db_err)?.map(|v| v.value());
            match version {
                None => {
                    meta.insert("schema_version", SCHEMA_VERSION).map_err(db_err)?;
                }
                Some(SCHEMA_VERSION) => {}
                Some(v) => {
                    return Err(CoordinatorError::Store(format!(
                        "state.redb has schema version {v}, this coordinator understands {SCHEMA_VERSION}"
                    )))
                }
            }
            txn.open_table(JOBS).map_err(db_err)?;
            txn.open_table(SHARDS).map_err(db_err)?;
        }
        txn.commit().map_err(db_err)?;
        Ok(Store { db })
    }

    /// Reads everything back.
    pub fn load(&self) -> Result<(Meta, Vec<JobRecord>, Vec<(u64, ShardRecord)>), CoordinatorError> {
        let txn = self.db.begin_read().map_err(db_err)?;
        let meta_t = txn.open_table(META).map_err(db_err)?;
        let get = |k: &str| -> Result<u64, CoordinatorError> { Ok(meta_t.get(k).map_err(db_err)?.map(|v| v.value()).unwrap_or(1)) };
        let meta = Meta { next_job_id: get("next_job_id")?, next_lease_id: get("next_lease_id")? };
        let jobs_t = txn.open_table(JOBS).map_err(db_err)?;
        let mut jobs = Vec::new();
        for row in jobs_t.iter().map_err(db_err)? {
            let (k, v) = row.map_err(db_err)?;
            let rec: JobRecord = serde_json::from_slice(v.value())
                .map_err(|e| CoordinatorError::Store(format!("job {} record: {e}", k.value())))?;
            jobs.push(rec);
        }
        let shards_t = txn.open_table(SHARDS).map_err(db_err)?;
        let mut shards = Vec::new();
        for row in shards_t.iter().map_err(db_err)? {
            let (k, v) = row.map_err(db_err)?;
            let (job, idx) = k.value();
            let rec: ShardRecord = serde_json::from_slice(v.value())
                .map_err(|e| CoordinatorError::Store(format!("job {job} shard {idx} record: {e}")))?;
            shards.push((job, rec));
        }
        Ok((meta, jobs, shards))
    }

    /// Writes the records named in `dirty` from `state`, in one durable transaction.
    pub fn persist(&self, state: &State, dirty: &BTreeSet<Dirty>) -> Result<(), CoordinatorError> {
        if dirty.is_empty() {
            return Ok(());
        }
        let txn = self.db.begin_write().map_err(db_err)?;
        {
            let mut meta_t = txn.open_table(META).map_err(db_err)?;
            let mut jobs_t = txn.open_table(JOBS).map_err(db_err)?;
            let mut shards_t = txn.open_table(SHARDS).map_err(db_err)?;
            let mut buf = Vec::new();
            for d in dirty {
                match *d {
                    Dirty::Meta => {
                        let m = state.meta();
                        meta_t.insert("next_job_id", m.next_job_id).map_err(db_err)?;
                        meta_t.insert("next_lease_id", m.next_lease_id).map_err(db_err)?;
                    }
                    Dirty::Job(id) => {
                        if let Some(rec) = state.job_record(id) {
                            buf.clear();
                            serde_json::to_writer(&mut buf, rec).map_err(db_err)?;
                            jobs_t.insert(id, buf.as_slice()).map_err(db_err)?;
                        }
                    }
                    Dirty::Shard(job, idx) => {
                        if let Some(rec) = state.shard_record(job, idx) {
                            buf.clear();
                            serde_json::to_writer(&mut buf, rec).map_err(db_err)?;
                            shards_t.insert((job, idx), buf.as_slice()).map_err(db_err)?;
                        }
                    }
                }
            }
        }
        txn.commit().map_err(db_err)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::*;
    use crate::state::{JobPlan, StateConfig};

    #[test]
    fn persist_and_reload_roundtrip() {
        let dir = std::env::temp_dir().join(format!("vega-store-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = StateConfig { lease_ms: 1000, max_attempts: 3 };
        let job;
        let lease;
        {
            let store = Store::open(&dir).unwrap();
            let mut st = State::new(cfg);
            job = st
                .submit(JobPlan {
                    spec_toml: "x".into(),
                    priority: 1,
                    source: "synthetic".into(),
                    seed: 3,
                    frame_start: 0,
                    frame_end: 8,
                    output: None,
                    shards: vec![
                        ShardRange { index: 0, frame_start: 0, frame_end: 4 },
                        ShardRange { index: 1, frame_start: 4, frame_end: 8 },
                    ],
                })
                .unwrap()
                .job_id;
            lease = st.lease("w", 0).grant.unwrap().lease_id;
            let d = st.take_dirty();
            store.persist(&st, &d).unwrap();
        }
        let store = Store::open(&dir).unwrap();
        let (meta, jobs, shards) = store.load().unwrap();
        assert_eq!(jobs.len(), 1);
        assert_eq!(shards.len(), 2);
        let mut st = State::restore(cfg, meta, jobs, shards, 0).unwrap();
        let rn = RenewRequest { worker: "w".into(), lease_id: lease, job_id: job, shard: 0, frames_done: 0, rejects: 0, frames_total: 4, frames_per_s: 0.0 };
        assert!(st.renew(&rn, 10).valid);
        let g = st.lease("w", 10).grant.unwrap();
        assert_eq!(g.shard.index, 1);
        assert!(g.lease_id > lease);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
