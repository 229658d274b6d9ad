//! Windowed running mean / std of SkiLD's priority normalisers (spec §2.6: window 20 000 of
//! per-batch means, zero-initialised), as `State/utils.py:Running`: the window starts full of
//! zeros, so early means are pulled towards 0; the variance uses the n − 1 denominator.

use std::collections::VecDeque;

/// Running statistics over the last `n` added vectors (per component).
#[derive(Debug, Clone, PartialEq)]
pub struct RunningWindow {
    n: usize,
    data: VecDeque<Vec<f64>>,
    /// Per-component window mean.
    pub mean: Vec<f64>,
    /// Per-component window variance (n − 1 denominator).
    pub variance: Vec<f64>,
}

impl RunningWindow {
    /// Window of `n ≥ 2` entries of `dims` components, pre-filled with zeros.
    pub fn new(n: usize, dims: usize) -> Self {
        assert!(n >= 2, "running window needs n ≥ 2");
        RunningWindow {
            n,
            data: VecDeque::from(vec![vec![0.0; dims]; n]),
            mean: vec![0.0; dims],
            variance: vec![0.0; dims],
        }
    }

    /// Push one vector, evicting the oldest.
    pub fn add(&mut self, x: &[f64]) {
        assert_eq!(x.len(), self.mean.len(), "running window dims");
        let gone = self.data.pop_front().expect("window is never empty");
        let n = self.n as f64;
        for k in 0..x.len() {
            let old_mean = self.mean[k];
            let new_mean = old_mean + (x[k] - gone[k]) / n;
            self.variance[k] +=
                (x[k] - gone[k]) * ((x[k] - new_mean) + (gone[k] - old_mean)) / (n - 1.0);
            self.mean[k] = new_mean;
        }
        self.data.push_back(x.to_vec());
    }

    /// Per-component std √max(var, 1e-20).
    pub fn stddev(&self) -> Vec<f64> {
        self.variance.iter().map(|v| v.max(1e-20).sqrt()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_direct_window_statistics() {
        let mut r = RunningWindow::new(3, 1);
        for x in [1.0, 2.0, 6.0, 4.0] {
            r.add(&[x]);
        }
        // Window now holds 2, 6, 4: mean 4, sample variance 4.
        assert!((r.mean[0] - 4.0).abs() < 1e-12);
        assert!((r.variance[0] - 4.0).abs() < 1e-12);
        let mut early = RunningWindow::new(4, 1);
        early.add(&[2.0]);
        assert_eq!(early.mean[0], 0.5, "zero-initialised window");
    }
}
