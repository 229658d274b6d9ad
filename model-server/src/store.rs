//! The last K weight versions, strictly increasing, with the newest on a watch channel so every
//! subscriber sees it without the publisher waiting for any of them.

use crate::weights::Weights;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::watch;

/// Why the store refused a publication or a lookup.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StoreError {
    /// A version not newer than the newest (and not a repeat of a held one).
    #[error("Weights.version = {version} is not newer than the newest version {newest}")]
    NotNewer {
        /// Version offered.
        version: u64,
        /// Newest held.
        newest: u64,
    },
    /// The same version number with other bytes than the held one.
    #[error("Weights.version = {version} is already held with CRC-32C {held:#010x}; this one has {got:#010x}")]
    Conflict {
        /// Version offered.
        version: u64,
        /// CRC of the held version.
        held: u32,
        /// CRC offered.
        got: u32,
    },
    /// Nothing published yet.
    #[error("no weights published yet")]
    Empty,
    /// The version is not (or no longer) held.
    #[error("weights version {version} is not held; held versions are {oldest}..={newest}")]
    NotFound {
        /// Version asked for.
        version: u64,
        /// Oldest held.
        oldest: u64,
        /// Newest held.
        newest: u64,
    },
}

impl From<StoreError> for tonic::Status {
    fn from(e: StoreError) -> tonic::Status {
        let message = e.to_string();
        match e {
            StoreError::NotNewer { .. } | StoreError::Conflict { .. } => {
                tonic::Status::failed_precondition(message)
            }
            StoreError::Empty | StoreError::NotFound { .. } => tonic::Status::not_found(message),
        }
    }
}

/// What a publication did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Published {
    /// A new newest version, broadcast to subscribers.
    New,
    /// A resend of a held (version, CRC): nothing changed (a retry after a lost reply).
    Repeat,
}

/// Newest weights, `None` before the first publication.
pub type Newest = Option<Arc<Weights>>;

/// The last `keep` versions.
#[derive(Debug)]
pub struct WeightStore {
    keep: usize,
    held: Mutex<VecDeque<Arc<Weights>>>,
    newest: watch::Sender<Newest>,
}

impl WeightStore {
    /// Keep the last `keep` versions (at least 1).
    pub fn new(keep: usize) -> Self {
        WeightStore {
            keep: keep.max(1),
            held: Mutex::new(VecDeque::new()),
            newest: watch::channel(None).0,
        }
    }

    /// How many versions are kept.
    pub fn keep(&self) -> usize {
        self.keep
    }

    fn held(&self) -> MutexGuard<'_, VecDeque<Arc<Weights>>> {
        // A panic elsewhere cannot leave the deque half-updated: every change is one push/pop.
        self.held.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Store `weights` as the newest version (checked by the caller: see `Weights::validate`).
    pub fn publish(&self, weights: Weights) -> Result<Published, StoreError> {
        let mut held = self.held();
        if let Some(same) = held.iter().find(|w| w.version == weights.version) {
            return if same.crc32c == weights.crc32c {
                Ok(Published::Repeat)
            } else {
                Err(StoreError::Conflict {
                    version: weights.version,
                    held: same.crc32c,
                    got: weights.crc32c,
                })
            };
        }
        if let Some(newest) = held.back() {
            if weights.version <= newest.version {
                return Err(StoreError::NotNewer {
                    version: weights.version,
                    newest: newest.version,
                });
            }
        }
        let weights = Arc::new(weights);
        held.push_back(weights.clone());
        while held.len() > self.keep {
            held.pop_front();
        }
        // Under the lock: subscribers see versions in the order they were stored.
        self.newest.send_replace(Some(weights));
        Ok(Published::New)
    }

    /// Version `version` (0 = the newest).
    pub fn get(&self, version: u64) -> Result<Arc<Weights>, StoreError> {
        let held = self.held();
        let (Some(oldest), Some(newest)) = (held.front(), held.back()) else {
            return Err(StoreError::Empty);
        };
        if version == 0 {
            return Ok(newest.clone());
        }
        held.iter()
            .find(|w| w.version == version)
            .cloned()
            .ok_or(StoreError::NotFound {
                version,
                oldest: oldest.version,
                newest: newest.version,
            })
    }

    /// The newest version, if any.
    pub fn newest(&self) -> Newest {
        self.newest.borrow().clone()
    }

    /// Held version numbers, oldest first.
    pub fn versions(&self) -> Vec<u64> {
        self.held().iter().map(|w| w.version).collect()
    }

    /// A receiver of the newest version; it sees only the latest when it lags.
    pub fn subscribe(&self) -> watch::Receiver<Newest> {
        self.newest.subscribe()
    }
}
