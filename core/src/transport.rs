//! The transport trait: one interface for in-process, iceoryx2 and gRPC shipping.
