//! Thread settings of candle's CPU kernels, fixed once at start-up (candle reads them when its
//! pools start, and `RAYON_NUM_THREADS` on every matmul).
//!
//! Two defaults differ from candle's, both measured with `skild bench learner`:
//! - `RAYON_NUM_THREADS` unset makes candle work out the core count on *every* matmul by
//!   reading /proc/cpuinfo (perf: ~2.4 % of the time in `show_cpuinfo`, plus syscalls); we set
//!   it once to the available parallelism.
//! - `CANDLE_NUM_THREADS` (the element-wise ops' barrier pool) defaults to 1: its helper threads
//!   spin, which cost 19 % of the samples of a learner benchmark, and our tensors are small.

use anyhow::{bail, Result};

/// Fill in the defaults above where the user set nothing. Call before the first tensor op.
pub fn set_defaults() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        std::env::set_var("RAYON_NUM_THREADS", cores.to_string());
    }
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}

/// `--threads N`: every kernel pool uses N threads. Must run before the first tensor op.
pub fn set(threads: Option<usize>) -> Result<()> {
    if let Some(n) = threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
        std::env::set_var("CANDLE_NUM_THREADS", n.to_string());
    }
    Ok(())
}
