//! Errors of the lower replay: every variant names the field and the offending value.

use crate::transition::BatchError;

/// What can go wrong when building, filling, sampling or restoring a [`super::LowerReplay`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    /// A setting no replay can have.
    #[error("replay setting `{field}` = {value}: {why}")]
    BadSettings {
        field: &'static str,
        value: String,
        why: &'static str,
    },
    /// The batch failed its own or the env spec's validation.
    #[error("rejected batch: {0}")]
    Batch(#[from] BatchError),
    /// A value the batch format allows but the replay cannot store (counter, z).
    #[error("rejected batch: transition {index}: `{field}` = {value}: {why}")]
    BadValue {
        field: &'static str,
        index: usize,
        value: u64,
        why: &'static str,
    },
    /// A new stream arrived but every sub-buffer is taken.
    #[error(
        "stream (actor {actor}, env {env}) is new but all {max_streams} sub-buffers are taken"
    )]
    TooManyStreams {
        actor: u32,
        env: u16,
        max_streams: usize,
    },
    /// Nothing to sample from.
    #[error("cannot sample {what}: the replay holds no transition with positive priority")]
    Empty { what: &'static str },
    /// A per-sample argument of the wrong length.
    #[error("`{field}` has {got} entries; the sampled batch has {expected}")]
    LengthMismatch {
        field: &'static str,
        got: usize,
        expected: usize,
    },
    /// A factor id ≥ N.
    #[error("factor {factor} is out of range (N = {num_factors})")]
    FactorOutOfRange { factor: usize, num_factors: usize },
    /// A written-back graph of the wrong shape.
    #[error("written-back graph {index}: {why} (value {value:#x})")]
    BadGraph {
        index: usize,
        value: u64,
        why: &'static str,
    },
    /// Reading or writing a checkpoint file failed.
    #[error("replay checkpoint {path}: {why}")]
    Io { path: String, why: String },
    /// A checkpoint whose content does not fit this replay.
    #[error("replay checkpoint field `{field}`: {why}")]
    Checkpoint { field: String, why: String },
}

/// [`ReplayError::LengthMismatch`] unless the per-sample argument `field` has `expected` entries.
pub(crate) fn check_len(
    field: &'static str,
    got: usize,
    expected: usize,
) -> Result<(), ReplayError> {
    if got == expected {
        Ok(())
    } else {
        Err(ReplayError::LengthMismatch {
            field,
            got,
            expected,
        })
    }
}
