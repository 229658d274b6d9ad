//! `--tls-cert`, `--tls-key`, `--tls-ca`: mutual TLS on a role's gRPC links (docs/security.md).

use anyhow::Result;
use clap::Args;
use skild_transport::grpc::{Tls, TlsFiles};
use std::path::PathBuf;

/// The TLS flags every gRPC role, `skild stats` and `skild health` take: all three or none,
/// as flags or as `SKILD_TLS_CERT`, `SKILD_TLS_KEY` and `SKILD_TLS_CA` (so that a container's
/// health check runs with its role's certificate).
#[derive(Args, Debug, Clone, Default)]
pub struct TlsArgs {
    /// PEM certificate (chain) of this role; with --tls-key and --tls-ca every gRPC link of it
    /// uses mutual TLS (servers refuse clients without a certificate signed by the CA).
    #[arg(long, env = "SKILD_TLS_CERT", requires_all = ["tls_key", "tls_ca"])]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "SKILD_TLS_KEY", requires_all = ["tls_cert", "tls_ca"])]
    pub tls_key: Option<PathBuf>,
    /// PEM CA certificate: peers' certificates must be signed by it (both directions).
    #[arg(long, env = "SKILD_TLS_CA", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
}

impl TlsArgs {
    /// The loaded files, or `None` without the flags.
    pub fn load(&self) -> Result<Option<Tls>> {
        let (Some(cert), Some(key), Some(ca)) = (&self.tls_cert, &self.tls_key, &self.tls_ca)
        else {
            return Ok(None);
        };
        Ok(Some(Tls::load(&TlsFiles {
            cert: cert.clone(),
            key: key.clone(),
            ca: ca.clone(),
        })?))
    }
}
