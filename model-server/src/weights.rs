//! One published set of weights and the checks every receiver applies to it (server on publish,
//! subscriber on receipt): version from 1, size limit, CRC-32C, safetensors header.

use prost::bytes::Bytes;
use skild_proto::v1::Weights as PbWeights;
use skild_proto::PROTOCOL_VERSION;
use tonic::Status;

/// Default largest safetensors payload accepted (bytes): the wide Rainbow nets of
/// cleaning_car are ~26 MB; 64 MiB leaves room for bigger configs.
pub const DEFAULT_MAX_WEIGHTS_BYTES: usize = 64 << 20;

/// gRPC message limit for a weights payload of `max_bytes`: the payload plus the few fields
/// and framing around it.
pub fn message_limit(max_bytes: usize) -> usize {
    max_bytes.saturating_add(64 << 10)
}

/// One weights version as held by the server and handed to actors.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Weights {
    /// Monotonic version, from 1.
    pub version: u64,
    /// Learner update step at which the weights were taken.
    pub learner_step: u64,
    /// Env steps consumed by the learner at that point.
    pub env_steps: u64,
    /// The safetensors file bytes.
    pub safetensors: Bytes,
    /// CRC-32C of `safetensors`.
    pub crc32c: u32,
}

/// What is wrong with a weights message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WeightsError {
    /// Versions start at 1.
    #[error("Weights.version = 0; versions start at 1")]
    ZeroVersion,
    /// Payload over the limit.
    #[error("Weights.safetensors is {len} bytes; this server accepts at most {limit}")]
    TooLarge {
        /// Payload size.
        len: usize,
        /// The limit.
        limit: usize,
    },
    /// The CRC does not match the bytes.
    #[error("Weights.crc32c = {got:#010x} but the {len} safetensors bytes have CRC-32C {computed:#010x}")]
    Crc {
        /// CRC carried by the message.
        got: u32,
        /// CRC of the bytes received.
        computed: u32,
        /// Payload size.
        len: usize,
    },
    /// The bytes are not a safetensors file.
    #[error("Weights.safetensors ({len} bytes) is not a safetensors file: {why}")]
    NotSafetensors {
        /// Payload size.
        len: usize,
        /// The parser's complaint.
        why: String,
    },
}

impl From<WeightsError> for Status {
    fn from(e: WeightsError) -> Status {
        let message = e.to_string();
        match e {
            WeightsError::ZeroVersion | WeightsError::NotSafetensors { .. } => {
                Status::invalid_argument(message)
            }
            WeightsError::TooLarge { .. } => Status::resource_exhausted(message),
            WeightsError::Crc { .. } => Status::data_loss(message),
        }
    }
}

impl Weights {
    /// Weights with the CRC-32C of `safetensors` computed here.
    pub fn new(version: u64, learner_step: u64, env_steps: u64, safetensors: Bytes) -> Self {
        let crc32c = crc32c::crc32c(&safetensors);
        Weights {
            version,
            learner_step,
            env_steps,
            safetensors,
            crc32c,
        }
    }

    /// The wire message (the payload is shared, not copied).
    pub fn to_proto(&self) -> PbWeights {
        PbWeights {
            protocol_version: PROTOCOL_VERSION,
            version: self.version,
            learner_step: self.learner_step,
            env_steps: self.env_steps,
            safetensors: self.safetensors.clone(),
            crc32c: self.crc32c,
        }
    }

    /// Check a received message (protocol version, version, size, CRC, safetensors header) and
    /// take it over.
    pub fn from_proto(pb: PbWeights, max_bytes: usize) -> Result<Self, Status> {
        skild_proto::check_version("Weights", pb.protocol_version)?;
        let weights = Weights {
            version: pb.version,
            learner_step: pb.learner_step,
            env_steps: pb.env_steps,
            safetensors: pb.safetensors,
            crc32c: pb.crc32c,
        };
        weights.validate(max_bytes)?;
        Ok(weights)
    }

    /// The content checks, cheapest first.
    pub fn validate(&self, max_bytes: usize) -> Result<(), WeightsError> {
        if self.version == 0 {
            return Err(WeightsError::ZeroVersion);
        }
        let len = self.safetensors.len();
        if len > max_bytes {
            return Err(WeightsError::TooLarge {
                len,
                limit: max_bytes,
            });
        }
        let computed = crc32c::crc32c(&self.safetensors);
        if computed != self.crc32c {
            return Err(WeightsError::Crc {
                got: self.crc32c,
                computed,
                len,
            });
        }
        // Header and offsets only: the tensors are not copied or interpreted here.
        safetensors::SafeTensors::read_metadata(&self.safetensors).map_err(|e| {
            WeightsError::NotSafetensors {
                len,
                why: e.to_string(),
            }
        })?;
        Ok(())
    }
}

/// A valid safetensors file of about `bytes` bytes (one f32 tensor `w`), for tests and the
/// broadcast benchmark: the real model size without needing a trained model.
pub fn synthetic_safetensors(bytes: usize, seed: u32) -> Bytes {
    let n = (bytes / 4).max(1);
    let data: Vec<u8> = (0..n as u32)
        .flat_map(|i| (i.wrapping_mul(2_654_435_761) ^ seed).to_le_bytes())
        .collect();
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![n], &data)
        .expect("shape matches the data length");
    let file = safetensors::serialize([("w", view)], None).expect("one f32 tensor serializes");
    Bytes::from(file)
}
