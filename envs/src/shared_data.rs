//! Locating the project's `shared/` folder (reference traces and fixtures), which sits beside
//! the repository checkout rather than inside it.

use std::path::{Path, PathBuf};

/// Environment variable that overrides where `shared/` is.
pub const SHARED_ENV_VAR: &str = "SKILD_SHARED";

/// The `shared/` folder: `$SKILD_SHARED` if set, else the first `shared/` holding `traces/` or
/// `fixtures/` found walking up from `start` (e.g. a crate's `CARGO_MANIFEST_DIR`).
pub fn find_shared_dir(start: &Path) -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os(SHARED_ENV_VAR) {
        return Some(PathBuf::from(dir));
    }
    start
        .ancestors()
        .map(|a| a.join("shared"))
        .find(|s| s.join("traces").is_dir() || s.join("fixtures").is_dir())
}
