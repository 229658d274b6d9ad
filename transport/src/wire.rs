//! The one mapping between the in-memory [`TransitionBatch`] and the protobuf
//! [`pb::TransitionBatch`] (`proto/skild.proto`). Columns move as `Bytes` without copying on
//! the way out; on the way in every length and value is checked (`TransitionBatch::from_columns`).

use prost::bytes::Bytes;
use skild_core::transition::{
    BatchDims, BatchError, BatchHeader, Column, TransitionBatch, NUM_COLUMNS,
};
use skild_proto::{v1 as pb, PROTOCOL_VERSION};

/// Why a message was rejected. Converts into the tonic `Status` a peer sees.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// `protocol_version` differs from ours.
    #[error(
        "{message}.protocol_version = {got}; this build speaks protocol_version {PROTOCOL_VERSION}"
    )]
    Version {
        /// Message type.
        message: &'static str,
        /// Version received.
        got: u32,
    },
    /// A required field is absent.
    #[error("{message}.{field} is missing")]
    Missing {
        /// Message type.
        message: &'static str,
        /// Field name.
        field: &'static str,
    },
    /// A field whose value cannot be right.
    #[error("{message}.{field} = {value}: {why}")]
    BadField {
        /// Message type.
        message: &'static str,
        /// Field name.
        field: &'static str,
        /// Value received.
        value: u64,
        /// What is wrong.
        why: &'static str,
    },
    /// The batch columns do not decode.
    #[error("TransitionBatch: {0}")]
    Batch(#[from] BatchError),
}

impl From<WireError> for tonic::Status {
    fn from(e: WireError) -> Self {
        match e {
            WireError::Version { .. } => tonic::Status::failed_precondition(e.to_string()),
            _ => tonic::Status::invalid_argument(e.to_string()),
        }
    }
}

/// Check the `protocol_version` of a message.
pub fn check_version(message: &'static str, got: u32) -> Result<(), WireError> {
    if got == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(WireError::Version { message, got })
    }
}

/// The proto field that carries column `c` (the whole column ⇄ field table).
fn field(msg: &mut pb::TransitionBatch, c: Column) -> &mut Bytes {
    match c {
        Column::Env => &mut msg.env,
        Column::Obs => &mut msg.obs,
        Column::NextObs => &mut msg.next_obs,
        Column::Action => &mut msg.action,
        Column::SkillFactor => &mut msg.skill_factor,
        Column::SkillParents => &mut msg.skill_parents,
        Column::SkillZ => &mut msg.skill_z,
        Column::CounterBefore => &mut msg.counter_before,
        Column::CounterAfter => &mut msg.counter_after,
        Column::Graph => &mut msg.graph,
        Column::TrueGraph => &mut msg.true_graph,
        Column::Rewards => &mut msg.rewards,
        Column::Flags => &mut msg.flags,
        Column::TaskSuccess => &mut msg.task_success,
        Column::Episode => &mut msg.episode,
        Column::Step => &mut msg.step,
    }
}

/// Encode a batch (its columns move into the message).
pub fn batch_to_proto(batch: TransitionBatch) -> pb::TransitionBatch {
    let (h, len, cols) = batch.into_parts();
    let mut msg = pb::TransitionBatch {
        protocol_version: PROTOCOL_VERSION,
        actor_id: h.actor_id,
        sender_epoch: h.sender_epoch,
        seq: h.seq,
        dims: Some(pb::BatchDims {
            num_factors: h.dims.num_factors as u32,
            num_vars: h.dims.num_vars as u32,
            num_tasks: h.dims.num_tasks as u32,
        }),
        len: len as u32,
        ..Default::default()
    };
    for (c, col) in Column::ALL.into_iter().zip(cols) {
        *field(&mut msg, c) = Bytes::from(col);
    }
    msg
}

fn narrow<T: TryFrom<u32>>(
    field: &'static str,
    value: u32,
    why: &'static str,
) -> Result<T, WireError> {
    T::try_from(value).map_err(|_| WireError::BadField {
        message: "BatchDims",
        field,
        value: value as u64,
        why,
    })
}

/// Decode and validate a batch.
pub fn batch_from_proto(mut msg: pb::TransitionBatch) -> Result<TransitionBatch, WireError> {
    check_version("TransitionBatch", msg.protocol_version)?;
    let d = msg.dims.take().ok_or(WireError::Missing {
        message: "TransitionBatch",
        field: "dims",
    })?;
    let dims = BatchDims {
        num_factors: narrow("num_factors", d.num_factors, "must be in 1..=31")?,
        num_vars: narrow("num_vars", d.num_vars, "must fit in u16")?,
        num_tasks: narrow("num_tasks", d.num_tasks, "must be at most 5")?,
    };
    if msg.seq == 0 {
        return Err(WireError::BadField {
            message: "TransitionBatch",
            field: "seq",
            value: 0,
            why: "seqs start at 1",
        });
    }
    let header = BatchHeader {
        actor_id: msg.actor_id,
        sender_epoch: msg.sender_epoch,
        seq: msg.seq,
        dims,
    };
    let cols: [Vec<u8>; NUM_COLUMNS] =
        Column::ALL.map(|c| Vec::from(std::mem::take(field(&mut msg, c))));
    Ok(TransitionBatch::from_columns(
        header,
        msg.len as usize,
        cols,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use skild_core::transition::synthetic_batch;

    const DIMS: BatchDims = BatchDims {
        num_factors: 6,
        num_vars: 18,
        num_tasks: 3,
    };

    fn stamped(len: usize) -> TransitionBatch {
        let mut b = synthetic_batch(3, DIMS, len, 17);
        b.header_mut().seq = 5;
        b.header_mut().sender_epoch = 99;
        b
    }

    #[test]
    fn round_trip_through_encoded_bytes() {
        use prost::Message;
        let batch = stamped(50);
        let bytes = batch_to_proto(batch.clone()).encode_to_vec();
        let back =
            batch_from_proto(pb::TransitionBatch::decode(bytes.as_slice()).unwrap()).unwrap();
        assert_eq!(back, batch);
    }

    #[test]
    fn bad_version_is_a_failed_precondition_naming_the_field() {
        let mut msg = batch_to_proto(stamped(2));
        msg.protocol_version = 0;
        let err = batch_from_proto(msg).unwrap_err();
        assert_eq!(
            err,
            WireError::Version {
                message: "TransitionBatch",
                got: 0
            }
        );
        let status = tonic::Status::from(err);
        assert_eq!(status.code(), tonic::Code::FailedPrecondition);
        assert!(status
            .message()
            .contains("TransitionBatch.protocol_version = 0"));
    }

    #[test]
    fn wrong_column_length_is_invalid_argument() {
        let mut msg = batch_to_proto(stamped(4));
        msg.graph = msg.graph.slice(..msg.graph.len() - 4);
        let status = tonic::Status::from(batch_from_proto(msg).unwrap_err());
        assert_eq!(status.code(), tonic::Code::InvalidArgument);
        assert!(
            status
                .message()
                .contains("column `graph` has 92 bytes; expected 96"),
            "{}",
            status.message()
        );
    }

    #[test]
    fn out_of_range_factor_and_bad_dims_are_rejected() {
        let mut msg = batch_to_proto(stamped(4));
        let mut factors = msg.skill_factor.to_vec();
        factors[1] = 200;
        msg.skill_factor = factors.into();
        assert!(matches!(
            batch_from_proto(msg),
            Err(WireError::Batch(BatchError::FactorOutOfRange {
                index: 1,
                value: 200,
                num_factors: 6
            }))
        ));

        let mut msg = batch_to_proto(stamped(4));
        msg.dims.as_mut().unwrap().num_factors = 300;
        let err = batch_from_proto(msg).unwrap_err();
        assert!(
            err.to_string().contains("BatchDims.num_factors = 300"),
            "{err}"
        );

        let mut msg = batch_to_proto(stamped(4));
        msg.dims = None;
        assert_eq!(
            batch_from_proto(msg).unwrap_err(),
            WireError::Missing {
                message: "TransitionBatch",
                field: "dims"
            }
        );

        let mut msg = batch_to_proto(stamped(4));
        msg.seq = 0;
        assert!(matches!(
            batch_from_proto(msg),
            Err(WireError::BadField { field: "seq", .. })
        ));
    }
}
