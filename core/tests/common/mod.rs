//! Helpers shared by the integration tests: locating `shared/` and loading fixtures.

#![allow(dead_code)]

use std::path::PathBuf;

/// The `shared/` directory: `$SKILD_SHARED`, else the first ancestor of this crate holding
/// `shared/fixtures`.
pub fn shared_dir() -> PathBuf {
    if let Ok(dir) = std::env::var("SKILD_SHARED") {
        return PathBuf::from(dir);
    }
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        if dir.join("shared").join("fixtures").is_dir() {
            return dir.join("shared");
        }
        if !dir.pop() {
            panic!(
                "no shared/fixtures directory above {}; set SKILD_SHARED to the shared/ directory",
                env!("CARGO_MANIFEST_DIR")
            );
        }
    }
}

/// Read and parse `shared/fixtures/<name>`.
pub fn fixture_json(name: &str) -> serde_json::Value {
    let path = shared_dir().join("fixtures").join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}
