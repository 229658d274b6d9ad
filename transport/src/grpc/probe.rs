//! Client-side probes of the standard parts every skild server carries: the gRPC health check,
//! the reflection service list and the `/metrics` page. Used to wait for a role to be ready
//! (`skild launch`) and by the tests.

use super::stats::{connect_channel, error_chain, ClientError};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
pub use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;
use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
use tonic_reflection::pb::v1::ServerReflectionRequest;

/// Health of `service` (`""` = the whole server) at `addr`, as the health service reports it.
pub async fn health(
    addr: &str,
    service: &str,
    timeout: Duration,
    tls: Option<&super::Tls>,
) -> Result<ServingStatus, ClientError> {
    let channel = super::stats::connect_channel_tls(addr, timeout, tls).await?;
    let reply = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: service.to_string(),
        })
        .await
        .map_err(|status| ClientError::Status {
            addr: addr.to_string(),
            status,
        })?;
    Ok(reply.into_inner().status())
}

/// Fully qualified names of the services `addr` lists through server reflection v1.
pub async fn list_services(addr: &str, timeout: Duration) -> Result<Vec<String>, ClientError> {
    let channel = connect_channel(addr, timeout).await?;
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let status = |status| ClientError::Status {
        addr: addr.to_string(),
        status,
    };
    let mut replies = ServerReflectionClient::new(channel)
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .map_err(status)?
        .into_inner();
    let reply = replies.message().await.map_err(status)?;
    match reply.and_then(|r| r.message_response) {
        Some(MessageResponse::ListServicesResponse(list)) => {
            Ok(list.service.into_iter().map(|s| s.name).collect())
        }
        Some(MessageResponse::ErrorResponse(e)) => Err(status(tonic::Status::new(
            tonic::Code::from(e.error_code),
            e.error_message,
        ))),
        other => Err(status(tonic::Status::internal(format!(
            "reflection answered ListServices with {other:?}"
        )))),
    }
}

/// `GET path` over HTTP/1.1 from `addr` (`HOST:PORT`): (status code, body).
pub async fn http_get(
    addr: &str,
    path: &str,
    timeout: Duration,
) -> Result<(u16, String), ClientError> {
    let unreachable = |why: String| ClientError::Unreachable {
        addr: addr.to_string(),
        why,
    };
    let exchange = async {
        let mut stream = tokio::net::TcpStream::connect(addr).await?;
        let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await?;
        let mut raw = Vec::new();
        stream.read_to_end(&mut raw).await?;
        Ok::<_, std::io::Error>(raw)
    };
    let raw = match tokio::time::timeout(timeout, exchange).await {
        Ok(Ok(raw)) => raw,
        Ok(Err(e)) => return Err(unreachable(error_chain(&e))),
        Err(_) => return Err(unreachable(format!("no answer within {timeout:?}"))),
    };
    let text = String::from_utf8_lossy(&raw);
    let (head, body) = text
        .split_once("\r\n\r\n")
        .ok_or_else(|| unreachable(format!("not an HTTP response: {text:?}")))?;
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| unreachable(format!("bad HTTP status line in {head:?}")))?;
    Ok((code, body.to_string()))
}
