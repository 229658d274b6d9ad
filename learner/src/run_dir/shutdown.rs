//! Clean stop on Ctrl-C / SIGTERM: a flag the training loop polls between steps so it can write a
//! final checkpoint, flush the metrics and exit. No async runtime is needed.
//!
//! The first signal sets the flag; a second one (the user insisting) exits the process at once
//! with status 130, as shells do for an interrupted command.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use super::error::{Result, RunDirError};

/// A shared "please stop" flag.
#[derive(Debug, Clone, Default)]
pub struct ShutdownSignal {
    requested: Arc<AtomicBool>,
}

/// The one flag the process-wide handler sets (a process can have only one such handler).
static PROCESS_SIGNAL: Mutex<Option<ShutdownSignal>> = Mutex::new(None);

impl ShutdownSignal {
    /// A flag not tied to any OS signal (tests, in-process stops).
    pub fn new() -> Self {
        Self::default()
    }

    /// The flag set by Ctrl-C (SIGINT) and SIGTERM. Installs the handler on first call; later
    /// calls return the same flag.
    pub fn install() -> Result<Self> {
        // The lock makes two first calls from different threads install one handler.
        let mut installed = PROCESS_SIGNAL
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(signal) = installed.as_ref() {
            return Ok(signal.clone());
        }
        let signal = ShutdownSignal::new();
        let flag = signal.clone();
        let count = AtomicUsize::new(0);
        ctrlc::set_handler(move || {
            if count.fetch_add(1, Ordering::SeqCst) > 0 {
                // Second signal: the user does not want to wait for the final checkpoint.
                std::process::exit(130);
            }
            flag.request();
        })
        .map_err(|e| RunDirError::Signal(e.to_string()))?;
        *installed = Some(signal.clone());
        Ok(signal)
    }

    /// Ask every holder of this flag to stop.
    pub fn request(&self) {
        self.requested.store(true, Ordering::SeqCst);
    }

    /// Whether a stop was asked for.
    pub fn is_requested(&self) -> bool {
        self.requested.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_flag() {
        let signal = ShutdownSignal::new();
        let seen_by_loop = signal.clone();
        assert!(!seen_by_loop.is_requested());
        signal.request();
        assert!(seen_by_loop.is_requested());
    }

    #[test]
    fn sigterm_sets_the_installed_flag() {
        let a = ShutdownSignal::install().unwrap();
        let b = ShutdownSignal::install().unwrap();
        assert!(Arc::ptr_eq(&a.requested, &b.requested));
        assert!(!a.is_requested());
        // One signal only: a second would exit the test process (by design).
        let status = std::process::Command::new("kill")
            .args(["-TERM", &std::process::id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        // The handler runs on ctrlc's thread; wait for it (bounded, not a timing assertion).
        for _ in 0..1000 {
            if b.is_requested() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(
            b.is_requested(),
            "SIGTERM did not reach the handler within 10 s"
        );
    }
}
