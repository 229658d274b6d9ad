//! The codec of every skild gRPC method: prost's, except that bytes which do not decode as the
//! expected message are INVALID_ARGUMENT naming the message and the decode error. tonic's default
//! is INTERNAL, which tells a peer that sent garbage that the server is at fault. The generated
//! servers and clients use this codec (`build.rs`: `codec_path`), so the mapping lives here only.

use prost::Message;
use std::marker::PhantomData;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic::Status;
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

/// Prost encoding with decode failures mapped to INVALID_ARGUMENT (see the module doc).
#[derive(Debug, Clone)]
pub struct SkildCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for SkildCodec<T, U> {
    fn default() -> Self {
        SkildCodec { _pd: PhantomData }
    }
}

impl<T, U> Codec for SkildCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = SkildDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstCodec::<T, U>::default().encoder()
    }

    fn decoder(&mut self) -> Self::Decoder {
        SkildDecoder {
            inner: ProstCodec::<T, U>::default().decoder(),
        }
    }
}

/// prost's decoder of `U`, its errors as INVALID_ARGUMENT.
#[derive(Debug, Clone)]
pub struct SkildDecoder<U> {
    inner: ProstDecoder<U>,
}

impl<U: Message + Default> Decoder for SkildDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        self.inner
            .decode(buf)
            .map_err(|e| undecodable(message_name::<U>(), e.message()))
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.inner.buffer_settings()
    }
}

/// The status for bytes that are not a `message`: `why` is the decode error.
pub fn undecodable(message: &str, why: &str) -> Status {
    Status::invalid_argument(format!("{message}: not a valid message: {why}"))
}

/// `skild_proto::v1::JoinRequest` → `JoinRequest`.
fn message_name<U>() -> &'static str {
    let full = std::any::type_name::<U>();
    full.rsplit("::").next().unwrap_or(full)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v1::JoinRequest;

    #[test]
    fn the_status_of_garbage_names_the_message_and_the_error() {
        assert_eq!(message_name::<JoinRequest>(), "JoinRequest");
        // A field tag of 0 is never valid protobuf.
        let why = JoinRequest::decode(&[0u8, 1][..]).unwrap_err().to_string();
        let s = undecodable(message_name::<JoinRequest>(), &why);
        assert_eq!(s.code(), tonic::Code::InvalidArgument);
        assert!(
            s.message()
                .starts_with("JoinRequest: not a valid message: "),
            "{}",
            s.message()
        );
        assert!(s.message().contains(&why), "{}", s.message());
    }
}
