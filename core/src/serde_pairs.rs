//! Maps with non-string keys (graph rows, stream keys) as JSON lists of `[key, value]` pairs,
//! sorted by key so checkpoints are byte-stable: `#[serde(with = "skild_core::serde_pairs")]`.

use serde::de::Deserialize;
use serde::ser::Serialize;
use serde::{Deserializer, Serializer};
use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;

/// A map that can be written as sorted pairs and rebuilt from them.
pub trait PairMap<K, V>: Sized {
    /// Entries sorted by key.
    fn sorted_pairs(&self) -> Vec<(&K, &V)>;
    /// Rebuild from pairs.
    fn from_pairs(pairs: Vec<(K, V)>) -> Self;
}

impl<K: Ord + Hash + Eq, V> PairMap<K, V> for HashMap<K, V> {
    fn sorted_pairs(&self) -> Vec<(&K, &V)> {
        let mut v: Vec<(&K, &V)> = self.iter().collect();
        v.sort_by(|a, b| a.0.cmp(b.0));
        v
    }
    fn from_pairs(pairs: Vec<(K, V)>) -> Self {
        pairs.into_iter().collect()
    }
}

impl<K: Ord, V> PairMap<K, V> for BTreeMap<K, V> {
    fn sorted_pairs(&self) -> Vec<(&K, &V)> {
        self.iter().collect()
    }
    fn from_pairs(pairs: Vec<(K, V)>) -> Self {
        pairs.into_iter().collect()
    }
}

/// Serialize a map as sorted `[key, value]` pairs.
pub fn serialize<M, K, V, S>(map: &M, s: S) -> Result<S::Ok, S::Error>
where
    M: PairMap<K, V>,
    K: Serialize,
    V: Serialize,
    S: Serializer,
{
    map.sorted_pairs().serialize(s)
}

/// Deserialize `[key, value]` pairs into a map.
pub fn deserialize<'de, M, K, V, D>(d: D) -> Result<M, D::Error>
where
    M: PairMap<K, V>,
    K: Deserialize<'de>,
    V: Deserialize<'de>,
    D: Deserializer<'de>,
{
    Ok(M::from_pairs(Vec::<(K, V)>::deserialize(d)?))
}
