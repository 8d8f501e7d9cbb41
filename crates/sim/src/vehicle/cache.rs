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
//!
//! Tables are kept under a [`TableKey`], the name a store and the server use too.

use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;
use std::sync::{Arc, Mutex, OnceLock};

use sha2::{Digest, Sha256};

use crate::dynamics::table::SimTable;
use crate::error::SimError;
use crate::rotor_api::{Rotor, RotorTable, TableSpec};

/// Tables kept by the process default cache and by [`TableCache::default`].
pub(crate) const DEFAULT_TABLE_CACHE_CAPACITY: usize = 32;

#[derive(Clone)]
struct Entry {
    key: TableKey,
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

/// The name of a rotor lookup table: which rotor (its geometry hash) on which grid (its
/// [`TableSpec`]), known before the table is built so that a store can be asked for it first.
/// The cache, the store (`rotor_tables.hash`) and the server (`/v1/rotor-tables/{key}`) use it.
///
/// Text form (`Display`, `FromStr`, serde): `rt1-` then 64 lowercase hex digits, the SHA-256
/// of a canonical serialisation of the rotor and grid: the bytes of
/// `flyby rotor table key v1\n`, the rotor's geometry hash (UTF-8) and a newline, then each
/// field of the [`TableSpec`] in declaration order (`v_min`, `v_fine_lo`, `v_fine_hi`,
/// `v_max`, `dv_fine`, `dv_coarse`, `omega_max` as the little-endian bits of the `f64`,
/// `omega_cells` as a little-endian `u64`, `rho` as `f64` bits). URL-safe as it is (one path
/// segment, no encoding). A new version (another serialisation) gets another prefix.
///
/// Keys before version 1 were the Debug text `"<geometry hash>|TableSpec { .. }"`: a database
/// that holds tables under those old keys keeps them, but no new key matches one, so those
/// tables are simply rebuilt (and stored under their new key) the first time they are needed.
#[derive(Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct TableKey(String);

impl TableKey {
    /// The version prefix of the text form.
    pub const PREFIX: &'static str = "rt1-";
    /// Characters of the text form: the prefix and 64 hex digits.
    pub const LEN: usize = 4 + 64;

    /// The key of the table of the rotor with this geometry hash on `spec`'s grid.
    pub fn new(geometry_hash: &str, spec: &TableSpec) -> TableKey {
        let TableSpec {
            v_min,
            v_fine_lo,
            v_fine_hi,
            v_max,
            dv_fine,
            dv_coarse,
            omega_max,
            omega_cells,
            rho,
        } = *spec;
        let mut h = Sha256::new();
        h.update(b"flyby rotor table key v1\n");
        h.update(geometry_hash.as_bytes());
        h.update(b"\n");
        for v in [v_min, v_fine_lo, v_fine_hi, v_max, dv_fine, dv_coarse, omega_max] {
            h.update(v.to_bits().to_le_bytes());
        }
        h.update((omega_cells as u64).to_le_bytes());
        h.update(rho.to_bits().to_le_bytes());
        let mut text = String::with_capacity(Self::LEN);
        text.push_str(Self::PREFIX);
        for b in h.finalize() {
            text.push_str(&format!("{b:02x}"));
        }
        TableKey(text)
    }

    /// The key of `rotor`'s default-grid table ([`TableSpec::for_rotor`]).
    pub fn for_rotor(rotor: &Rotor) -> TableKey {
        TableKey::new(rotor.geometry_hash(), &TableSpec::for_rotor(rotor))
    }

    /// The text form.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for TableKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl fmt::Debug for TableKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "TableKey({})", self.0)
    }
}

impl FromStr for TableKey {
    type Err = SimError;
    /// Checks the version prefix, the length and the characters (lowercase hex).
    fn from_str(s: &str) -> Result<TableKey, SimError> {
        let bad = |rule: String| SimError::invalid("rotor table key", "key", rule);
        let Some(hex) = s.strip_prefix(Self::PREFIX) else {
            return Err(bad(format!(
                "must start with the version prefix `{}` (got `{}`)",
                Self::PREFIX,
                s.escape_debug()
            )));
        };
        if s.len() != Self::LEN {
            return Err(bad(format!(
                "must have {} characters, `{}` and 64 hex digits (got {})",
                Self::LEN,
                Self::PREFIX,
                s.len()
            )));
        }
        if !hex
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
        {
            return Err(bad(format!(
                "must be `{}` followed by lowercase hex digits 0-9 a-f only (got `{}`)",
                Self::PREFIX,
                s.escape_debug()
            )));
        }
        Ok(TableKey(s.to_string()))
    }
}

impl From<TableKey> for String {
    fn from(k: TableKey) -> String {
        k.0
    }
}

impl TryFrom<String> for TableKey {
    type Error = SimError;
    fn try_from(s: String) -> Result<TableKey, SimError> {
        s.parse()
    }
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
            key: TableKey::new(table.geometry_hash(), table.spec()),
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

    /// The bytes of the table kept under `key`, if held.
    pub fn bytes_of(&self, key: &TableKey) -> Option<Vec<u8>> {
        let t = self
            .lock()
            .entries
            .iter()
            .find(|e| e.key == *key)
            .map(|e| e.table.clone())?;
        Some(t.to_bytes())
    }

    /// Whether a table is kept under `key`.
    pub fn contains(&self, key: &TableKey) -> bool {
        self.lock().entries.iter().any(|e| e.key == *key)
    }

    /// The default-grid table ([`TableSpec::for_rotor`]) of `rotor`, if held.
    pub fn get(&self, rotor: &Rotor) -> Option<Arc<RotorTable>> {
        let k = TableKey::for_rotor(rotor);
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
        let k = TableKey::new(rotor.geometry_hash(), &spec);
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
