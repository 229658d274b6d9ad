//! Where transitions are shipped: iceoryx2 (same host) and gRPC (any host) transports.
