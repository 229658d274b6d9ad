//! HTTP/2 flow-control windows of every gRPC server and client of the service: a multi-MiB
//! weight message or transition batch is not throttled by per-64-KiB window updates.

/// Per-stream window (bytes).
pub const STREAM_WINDOW: u32 = 8 << 20;
/// Connection-level window (bytes), shared by all streams of a connection.
pub const CONNECTION_WINDOW: u32 = 16 << 20;
