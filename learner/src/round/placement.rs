//! What differs between placements of the round: the [`Placement`] hooks and the transports a
//! learner receives from ([`Inbox`]).

use skild_core::transition::BatchView;
use skild_core::transport::{BatchId, TransitionReceiver};
use skild_core::weights::WeightsBundle;
use skild_transport::grpc::GrpcIngest;
use skild_transport::iceoryx::ShmReceiver;

use crate::error::RunError;
use crate::skill_learner::{LearnerError, SkillLearner};

/// What differs between placements, called by the round at fixed points.
pub trait Placement {
    /// New acting weights of `learner`: hand them to the actors.
    fn hand_over(&mut self, bundle: &WeightsBundle, learner: &SkillLearner)
        -> Result<(), RunError>;
    /// May a checkpoint be taken now (a resumed run must continue the same episodes)?
    fn at_checkpoint_point(&self) -> bool {
        true
    }
    /// Files of the placement's own roles for a checkpoint (name, bytes).
    fn role_files(&self) -> Result<Vec<(&'static str, Vec<u8>)>, RunError> {
        Ok(Vec::new())
    }
    /// A checkpoint at `env_steps` was written.
    fn checkpointed(&mut self, _env_steps: u64) -> Result<(), RunError> {
        Ok(())
    }
    /// `batch` is stored; called before it is acknowledged.
    fn stored(&mut self, _batch: BatchView<'_>) -> Result<(), RunError> {
        Ok(())
    }
    /// Hold the acks of a drain until one [`Placement::commit`] covers its batches (group
    /// commit: `train.durability = host`)?
    fn group_commit(&self) -> bool {
        false
    }
    /// Make every batch [`Placement::stored`] so far durable (under group commit, before acks).
    fn commit(&mut self) -> Result<(), RunError> {
        Ok(())
    }
    /// A stored batch of `transitions` from `actor_id` was acknowledged.
    fn acknowledged(&mut self, _actor_id: u32, _transitions: u64) {}
    /// The learner could not store a batch of `actor_id` (it wrote nothing). Fatal unless the
    /// placement says otherwise.
    fn refused(&mut self, _actor_id: u32, error: LearnerError) -> Result<(), RunError> {
        Err(error.into())
    }
}

/// A transport the learner receives from.
pub enum Inbox {
    /// Actors in this process.
    InProcess(skild_core::transport::in_process::InProcessReceiver),
    /// Actors on any host.
    Grpc(GrpcIngest),
    /// Actors on this host, over shared memory (stored straight from the sample).
    Shm(ShmReceiver),
}

impl Inbox {
    /// Hand the next waiting batch to `store` where it lies; `None` if none is waiting.
    pub(super) fn take<R>(
        &mut self,
        store: impl FnOnce(BatchView<'_>) -> R,
    ) -> Result<Option<R>, RunError> {
        Ok(match self {
            Inbox::InProcess(rx) => rx.try_recv_with(store)?,
            Inbox::Grpc(rx) => rx.try_recv_with(store)?,
            Inbox::Shm(rx) => rx.try_recv_with(store)?,
        })
    }

    pub(super) fn ack(&mut self, id: BatchId) -> Result<(), RunError> {
        match self {
            Inbox::InProcess(rx) => rx.ack(id)?,
            Inbox::Grpc(rx) => rx.ack(id)?,
            Inbox::Shm(rx) => rx.ack(id)?,
        }
        Ok(())
    }
}
