//! Log output: `tracing` events to stderr, coloured only when stderr is a terminal, so a log
//! redirected to a file or a pipe holds plain text.

use std::io::IsTerminal;

/// Install the global subscriber for `filter` (tracing `EnvFilter` syntax). ANSI colour codes
/// are written only to a terminal, and never when `NO_COLOR` is set to a non-empty value.
pub fn init(filter: tracing_subscriber::EnvFilter) {
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(colour_wanted())
        .init();
}

fn colour_wanted() -> bool {
    let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
    !no_color && std::io::stderr().is_terminal()
}
