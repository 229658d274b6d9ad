//! A scratch directory for tests, unique per test and process, removed on drop.

use std::path::{Path, PathBuf};

/// A fresh empty directory under the system temp dir.
pub(crate) struct TestDir(PathBuf);

impl TestDir {
    /// Create `<tmp>/skild-learner-<label>-<pid>-<n>`, empty.
    pub(crate) fn new(label: &str) -> Self {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let path =
            std::env::temp_dir().join(format!("skild-learner-{label}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("create test dir");
        TestDir(path)
    }

    /// The directory.
    pub(crate) fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
