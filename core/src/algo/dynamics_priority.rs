//! Priority of the dynamics replay tree after a dynamics update (spec §2.6, §4A.1): each
//! variable's prediction error e_v is turned into a surprise weight with a running normal model,
//!   w_v = 1 / (1 − Φ((e_v − μ_v)/σ_v)),  Φ clipped at 1 − 10/buffer_len,  priority = Σ_v w_v,
//! where μ_v, σ_v are the windowed (20 000, zero-initialised) statistics of the per-batch mean
//! errors, updated with this batch first (SkiLD `update_weight`, tree `dynamics`, α = 0.6).

use serde::{Deserialize, Serialize};

use crate::replay::running_window::RunningWindow;

/// How a dynamics update turns the sample's per-variable errors into replay priorities.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DynamicsPriority {
    /// The reference's surprise weight Σ_v 1/(1 − Φ(z_v)) (spec §2.6). Its σ_v is the spread of
    /// per-batch *means*, so a variable a little above its mean already reaches the cap: the
    /// weight counts how many variables are surprising more than how badly.
    #[default]
    Surprise,
    /// Plain loss-proportional PER: Σ_v e_v + [`NLL_PRIORITY_FLOOR`], so a transition's
    /// priority grows with how badly the model predicts it.
    Nll,
}

/// Added to the NLL priority so that well-predicted transitions are still drawn now and then.
pub const NLL_PRIORITY_FLOOR: f64 = 0.01;

/// Loss-proportional priorities: Σ_v |e_v| + floor per row.
pub fn nll_priorities(pred_error: &[Vec<f32>]) -> Vec<f64> {
    pred_error
        .iter()
        .map(|row| row.iter().map(|e| e.abs() as f64).sum::<f64>() + NLL_PRIORITY_FLOOR)
        .collect()
}

/// Window of the running per-variable error statistics (fixed in the reference).
pub const PRED_ERROR_WINDOW: usize = 20_000;

/// Complementary error function, |relative error| < 1.2e-7 (Chebyshev fit, Numerical Recipes).
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Upper tail 1 − Φ(y) of the standard normal, computed without cancellation.
pub fn normal_upper_tail(y: f64) -> f64 {
    0.5 * erfc(y / std::f64::consts::SQRT_2)
}

/// Priorities of a batch from per-variable errors `pred_error` (batch rows of V values);
/// updates `stats` (V components) with the batch mean first.
pub fn dynamics_priorities(
    pred_error: &[Vec<f32>],
    stats: &mut RunningWindow,
    buffer_len: usize,
) -> Vec<f64> {
    if pred_error.is_empty() {
        return Vec::new();
    }
    let v = pred_error[0].len();
    let mut batch_mean = vec![0.0; v];
    for row in pred_error {
        for (m, e) in batch_mean.iter_mut().zip(row) {
            *m += e.abs() as f64 / pred_error.len() as f64;
        }
    }
    stats.add(&batch_mean);
    let sd = stats.stddev();
    let min_tail = 10.0 / buffer_len as f64;
    pred_error
        .iter()
        .map(|row| {
            row.iter()
                .enumerate()
                .map(|(k, e)| {
                    let tail = normal_upper_tail((e.abs() as f64 - stats.mean[k]) / sd[k]);
                    1.0 / tail.max(min_tail)
                })
                .sum()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_tail_matches_known_values() {
        assert!((normal_upper_tail(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_upper_tail(1.0) - 0.158_655_253_9).abs() < 1e-7);
        assert!((normal_upper_tail(-2.0) - 0.977_249_868_1).abs() < 1e-7);
    }

    #[test]
    fn surprising_errors_get_larger_priority_and_clip() {
        let mut stats = RunningWindow::new(4, 2);
        stats.add(&[0.1, 0.1]);
        stats.add(&[0.2, 0.1]);
        let p = dynamics_priorities(&[vec![0.0, 0.0], vec![5.0, 0.1]], &mut stats, 100);
        assert!(p[1] > p[0]);
        // Variable 0 of row 1 is far in the tail: its weight is capped at buffer_len / 10 = 10.
        assert!(p[1] >= 10.0 && p[1] <= 20.0 + 1e-9, "priority {}", p[1]);
    }

    #[test]
    fn nll_priorities_grow_with_the_error_where_surprise_saturates() {
        // Batch means of a rarely surprising variable: the window's spread is small.
        let mut stats = RunningWindow::new(20, 1);
        for k in 0..19 {
            stats.add(&[0.01 + 0.01 * (k % 2) as f64]);
        }
        // A batch of 100 well-predicted rows, one a little wrong, one badly wrong.
        let mut rows = vec![vec![0.0f32]; 100];
        rows.extend([vec![0.5], vec![5.0]]);
        let surprise = dynamics_priorities(&rows, &mut stats, 100);
        assert_eq!(surprise[100], 10.0, "capped at buffer_len / 10");
        assert_eq!(surprise[101], 10.0, "the same cap, ten times the error");
        let nll = nll_priorities(&rows);
        assert!((nll[100] - 0.51).abs() < 1e-6 && (nll[101] - 5.01).abs() < 1e-6);
        assert_eq!(nll[0], NLL_PRIORITY_FLOOR);
    }
}
