//! [`TableCache`]: rotor lookup tables shared between vehicles, fed and read by callers.
//!
//! A table takes about a second to solve and co-design builds many vehicles that share a
//! rotor, so tables are kept by rotor (geometry hash and grid). A cache is a cheap handle
//! (`Clone` shares it; `Send + Sync`) holding at most `capacity` tables; the oldest inserted
//! goes first. Callers create their own ([`TableCache::new`]), pre-fill it from stored bytes
//! ([`TableCache::insert_bytes`], the bytes of [`RotorTable::to_bytes`]) and read back the
//! bytes of a table it built ([`TableCache::bytes`], [`crate::Vehicle::table_bytes`]) to
//! persist it. [`crate::Vehicle::from_spec`] uses the process default
//! ([`TableCache::global`]), which callers can feed in the same way.
//!
//! Two threads asking at the same time for a rotor that is not cached may both build it; the
//! tables are identical (a build does not depend on the thread count), so either is kept.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, OnceLock};

use crate::dynamics::table::SimTable;
use crate::error::SimError;
use crate::rotor_api::{Rotor, RotorTable, TableSpec};

/// Tables kept by the process default cache and by [`TableCache::default`].
pub const DEFAULT_TABLE_CACHE_CAPACITY: usize = 32;

#[derive(Clone)]
struct Entry {
    key: String,
    content_hash: String,
    table: Arc<RotorTable>,
    sim: Arc<SimTable>,
}

struct Inner {
    capacity: usize,
    entries: VecDeque<Entry>,
}

/// A bounded, thread-safe cache of rotor tables by rotor (see the module docs).
#[derive(Clone)]
pub struct TableCache {
    inner: Arc<Mutex<Inner>>,
}

impl std::fmt::Debug for TableCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let g = self.lock();
        f.debug_struct("TableCache")
            .field("capacity", &g.capacity)
            .field("tables", &g.entries.len())
            .finish()
    }
}

impl Default for TableCache {
    fn default() -> Self {
        TableCache::new(DEFAULT_TABLE_CACHE_CAPACITY)
    }
}

pub(crate) type Tables = (Arc<RotorTable>, Arc<SimTable>);

fn key(geometry_hash: &str, spec: &TableSpec) -> String {
    format!("{geometry_hash}|{spec:?}")
}

/// The key a rotor's default-grid table is kept under (its geometry hash and grid): known
/// before the table is built, so a store can be asked for it first.
pub fn table_key(rotor: &Rotor) -> String {
    key(rotor.geometry_hash(), &TableSpec::for_rotor(rotor))
}

impl TableCache {
    /// An empty cache holding at most `capacity` tables (at least 1).
    pub fn new(capacity: usize) -> TableCache {
        TableCache {
            inner: Arc::new(Mutex::new(Inner {
                capacity: capacity.max(1),
                entries: VecDeque::new(),
            })),
        }
    }

    /// The process default cache ([`DEFAULT_TABLE_CACHE_CAPACITY`] tables), used by
    /// [`crate::Vehicle::from_spec`].
    pub fn global() -> &'static TableCache {
        static G: OnceLock<TableCache> = OnceLock::new();
        G.get_or_init(TableCache::default)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Most tables kept.
    pub fn capacity(&self) -> usize {
        self.lock().capacity
    }

    /// Tables held now.
    pub fn len(&self) -> usize {
        self.lock().entries.len()
    }

    /// No table held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Content hashes ([`RotorTable::content_hash`]) of the tables held, oldest first.
    pub fn hashes(&self) -> Vec<String> {
        self.lock()
            .entries
            .iter()
            .map(|e| e.content_hash.clone())
            .collect()
    }

    /// Drops every table.
    pub fn clear(&self) {
        self.lock().entries.clear();
    }

    /// Adds a table given as the bytes of [`RotorTable::to_bytes`]; returns its content hash.
    /// Corrupted or foreign bytes are refused ([`SimError::Rotor`], origin `table bytes`). A
    /// table for a rotor already held replaces it.
    pub fn insert_bytes(&self, bytes: &[u8]) -> Result<String, SimError> {
        let table = RotorTable::from_bytes(bytes, None).map_err(|source| SimError::Rotor {
            origin: "table bytes".into(),
            source,
        })?;
        self.insert_table(table)
    }

    /// Adds a table; returns its content hash.
    pub fn insert_table(&self, table: RotorTable) -> Result<String, SimError> {
        let sim = SimTable::new(&table).ok_or_else(|| {
            SimError::invalid("table bytes", "rotor table", "the table's grid is inconsistent")
        })?;
        let entry = Entry {
            key: key(table.geometry_hash(), table.spec()),
            content_hash: table.content_hash(),
            table: Arc::new(table),
            sim: Arc::new(sim),
        };
        let hash = entry.content_hash.clone();
        self.put(entry);
        Ok(hash)
    }

    fn put(&self, entry: Entry) {
        let mut g = self.lock();
        g.entries.retain(|e| e.key != entry.key);
        while g.entries.len() >= g.capacity {
            g.entries.pop_front();
        }
        g.entries.push_back(entry);
    }

    /// The bytes ([`RotorTable::to_bytes`]) of the table with this content hash, if held.
    pub fn bytes(&self, content_hash: &str) -> Option<Vec<u8>> {
        let t = self
            .lock()
            .entries
            .iter()
            .find(|e| e.content_hash == content_hash)
            .map(|e| e.table.clone())?;
        Some(t.to_bytes())
    }

    /// The bytes of the table kept under `key` ([`table_key`]), if held.
    pub fn bytes_for_key(&self, key: &str) -> Option<Vec<u8>> {
        let t = self
            .lock()
            .entries
            .iter()
            .find(|e| e.key == key)
            .map(|e| e.table.clone())?;
        Some(t.to_bytes())
    }

    /// Whether a table is kept under `key` ([`table_key`]).
    pub fn contains_key(&self, key: &str) -> bool {
        self.lock().entries.iter().any(|e| e.key == key)
    }

    /// The default-grid table ([`TableSpec::for_rotor`]) of `rotor`, if held.
    pub fn get(&self, rotor: &Rotor) -> Option<Arc<RotorTable>> {
        let k = key(rotor.geometry_hash(), &TableSpec::for_rotor(rotor));
        self.lock()
            .entries
            .iter()
            .find(|e| e.key == k)
            .map(|e| e.table.clone())
    }

    /// The default-grid table of `rotor` with the sim's copy, built (and kept) if not held.
    pub(crate) fn tables_for(
        &self,
        rotor: &Rotor,
    ) -> Result<(Tables, String), Option<flyby_rotor::RotorError>> {
        let spec = TableSpec::for_rotor(rotor);
        let k = key(rotor.geometry_hash(), &spec);
        if let Some(e) = self.lock().entries.iter().find(|e| e.key == k) {
            return Ok(((e.table.clone(), e.sim.clone()), e.content_hash.clone()));
        }
        let table = RotorTable::build(rotor, &spec).map_err(Some)?;
        let sim = SimTable::new(&table).ok_or(None)?;
        let entry = Entry {
            key: k,
            content_hash: table.content_hash(),
            table: Arc::new(table),
            sim: Arc::new(sim),
        };
        let out = (
            (entry.table.clone(), entry.sim.clone()),
            entry.content_hash.clone(),
        );
        self.put(entry);
        Ok(out)
    }
}
