//! C51 distributional target and loss of the lower Rainbow learner (spec §2.4, §4A.2).
//!
//! Support z_j = v_min + j·Δz, j = 0..51, Δz = (v_max − v_min)/(atoms − 1) on [−10, 10].
//! For a sample t with n-step window (§3.3): shifted support T z_j = Σ_{k<m} γ^k r_{t+k} +
//! γ^m·[¬term]·z_j; next distribution p = target net at the bootstrap state, action a* =
//! argmax_a Σ_j z_j p_online(s, a)_j (double-Q style); projection
//! m_j = Σ_i clamp(1 − |clip(T z_i) − z_j|/Δz, 0, 1) · p_i.
//! Loss = mean_b w_b · CE_b with CE_b = −Σ_j m_j log(q_j + 1e-8); CE_b is the new PER "TD error".
//!
//! Bootstrap state: tianshou 0.5.1 (the reference) evaluates p and a* at obs_next of the *sampled*
//! transition (s_{t+1}) and shifts only the support by the n-step return
//! ([`BootstrapState::SampledNext`]); the textbook form uses obs_next of the window's last slot
//! (s_{t+n}, [`BootstrapState::WindowEnd`]).

use super::nstep::NstepWindow;
use candle_core::{Result as CandleResult, Tensor};
use serde::{Deserialize, Serialize};

/// Offset inside log() of the cross-entropy (tianshou's constant).
pub const LOG_EPS: f64 = 1e-8;

/// Where the next-state distribution and greedy action of the C51 target are evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BootstrapState {
    /// obs_next of the sampled transition, s_{t+1} (tianshou 0.5.1, the reference numbers).
    #[default]
    SampledNext,
    /// obs_next of the last slot of the n-step window, s_{t+n} (textbook n-step C51).
    WindowEnd,
}

impl BootstrapState {
    /// Slot whose obs_next feeds the target distribution for this window.
    pub fn slot(self, window: &NstepWindow) -> usize {
        match self {
            BootstrapState::SampledNext => window.chain[0],
            BootstrapState::WindowEnd => window.last(),
        }
    }
}

/// The fixed C51 support.
#[derive(Debug, Clone, PartialEq)]
pub struct C51Support {
    /// Lowest atom value.
    pub v_min: f32,
    /// Highest atom value.
    pub v_max: f32,
    /// Atom values z_j, (atoms,), f32 as the networks use them.
    pub atoms: Vec<f32>,
}

impl C51Support {
    /// `num_atoms ≥ 2` evenly spaced atoms on [v_min, v_max].
    pub fn new(v_min: f32, v_max: f32, num_atoms: usize) -> Self {
        assert!(
            num_atoms >= 2 && v_max > v_min,
            "C51 support needs ≥ 2 atoms on a non-empty range"
        );
        let step = (v_max as f64 - v_min as f64) / (num_atoms - 1) as f64;
        let atoms = (0..num_atoms)
            .map(|j| (v_min as f64 + j as f64 * step) as f32)
            .collect();
        C51Support {
            v_min,
            v_max,
            atoms,
        }
    }

    /// Number of atoms.
    pub fn num_atoms(&self) -> usize {
        self.atoms.len()
    }

    /// Atom spacing Δz.
    pub fn delta_z(&self) -> f64 {
        (self.v_max as f64 - self.v_min as f64) / (self.atoms.len() - 1) as f64
    }

    /// The n-step shifted support T z_j of one window, (atoms,).
    pub fn shifted(&self, window: &NstepWindow) -> Vec<f32> {
        self.atoms
            .iter()
            .map(|&z| window.value(z as f64) as f32)
            .collect()
    }

    /// Expected Q per action from a (actions, atoms) probability table, row-major.
    pub fn expected_q(&self, probs: &[f32]) -> Vec<f64> {
        probs
            .chunks(self.atoms.len())
            .map(|row| {
                row.iter()
                    .zip(&self.atoms)
                    .map(|(p, z)| *p as f64 * *z as f64)
                    .sum()
            })
            .collect()
    }

    /// Greedy action of a (actions, atoms) probability table (first maximum wins).
    pub fn greedy_action(&self, probs: &[f32]) -> usize {
        let q = self.expected_q(probs);
        let mut best = 0;
        for (a, v) in q.iter().enumerate() {
            if *v > q[best] {
                best = a;
            }
        }
        best
    }

    /// Project `next_dist` (atoms,) placed on `shifted` support (atoms,) back onto the support.
    /// Element-wise terms in f32 (as the reference), accumulation in f64.
    ///
    /// Each source atom only weighs on the support atoms within one spacing of it, so only
    /// those are visited. Every m_j still sums its non-zero terms in source order, and the
    /// terms left out are exact zeros, so this gives the bits of the dense double loop of the
    /// module doc (`projection_visits_only_neighbours_with_the_dense_bits` checks it).
    pub fn project(&self, shifted: &[f32], next_dist: &[f32]) -> Vec<f32> {
        let dz = self.delta_z() as f32;
        let n = self.atoms.len();
        let mut m = vec![0.0f64; n];
        for (&tz, &p) in shifted.iter().zip(next_dist) {
            let tz = tz.clamp(self.v_min, self.v_max);
            // Nearest lower atom by arithmetic; two atoms of margin each side cover the
            // rounding of the support's f32 values.
            let below = ((tz - self.v_min) / dz).floor().max(0.0) as usize;
            let hi = (below + 3).min(n);
            let lo = below.saturating_sub(2).min(hi);
            for (m_j, &z) in m[lo..hi].iter_mut().zip(&self.atoms[lo..hi]) {
                let w = (1.0 - (tz - z).abs() / dz).clamp(0.0, 1.0);
                *m_j += (w * p) as f64;
            }
        }
        m.into_iter().map(|v| v as f32).collect()
    }
}

/// Per-sample cross-entropy −Σ_j m_j log(q_j + 1e-8): target (batch, atoms), current
/// distribution of the taken action (batch, atoms) → (batch,). Differentiable in `current`.
pub fn cross_entropy_per_sample(target: &Tensor, current: &Tensor) -> CandleResult<Tensor> {
    let log_q = (current + LOG_EPS)?.log()?;
    (target * log_q)?.sum(1)?.neg()
}

/// IS-weighted mean loss mean_b w_b · CE_b: `ce` (batch,), `weights` (batch,).
pub fn weighted_loss(ce: &Tensor, weights: &Tensor) -> CandleResult<Tensor> {
    (ce * weights)?.mean_all()
}

/// Pick the distribution of the taken action: `dist` (batch, actions, atoms), `act` (batch,) u32
/// → (batch, atoms).
pub fn taken_action_dist(dist: &Tensor, act: &Tensor) -> CandleResult<Tensor> {
    let (b, _a, atoms) = dist.dims3()?;
    let idx = act
        .reshape((b, 1, 1))?
        .broadcast_as((b, 1, atoms))?
        .contiguous()?;
    dist.gather(&idx, 1)?.squeeze(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_keeps_mass_and_splits_between_neighbours() {
        let s = C51Support::new(-1.0, 1.0, 3);
        let mut p = vec![0.0f32; 3];
        p[1] = 1.0;
        // mass at 0.25 → 75 % on atom 0.0, 25 % on atom 1.0; beyond v_max clamps onto v_max.
        let m = s.project(&[0.0, 0.25, 0.0], &p);
        assert!((m[1] - 0.75).abs() < 1e-6 && (m[2] - 0.25).abs() < 1e-6 && m[0] == 0.0);
        let m = s.project(&[0.0, 7.0, 0.0], &p);
        assert_eq!(m, vec![0.0, 0.0, 1.0]);
    }

    /// The projection as the module doc writes it: every source atom against every atom.
    fn dense_projection(s: &C51Support, shifted: &[f32], next_dist: &[f32]) -> Vec<f32> {
        let dz = s.delta_z() as f32;
        s.atoms
            .iter()
            .map(|&z| {
                let mut m = 0.0f64;
                for (&tz, &p) in shifted.iter().zip(next_dist) {
                    let tz = tz.clamp(s.v_min, s.v_max);
                    let w = (1.0 - (tz - z).abs() / dz).clamp(0.0, 1.0);
                    m += (w * p) as f64;
                }
                m as f32
            })
            .collect()
    }

    proptest::proptest! {
        #[test]
        fn projection_visits_only_neighbours_with_the_dense_bits(
            ret in -30.0f64..30.0,
            discount in 0.0f64..1.0,
            logits in proptest::collection::vec(-5.0f32..5.0, 51),
            atom_on_support in 0usize..51,
        ) {
            let s = C51Support::new(-10.0, 10.0, 51);
            let e: Vec<f32> = logits.iter().map(|l| l.exp()).collect();
            let total: f32 = e.iter().sum();
            let dist: Vec<f32> = e.iter().map(|v| v / total).collect();
            // A shifted support as an n-step window makes it, and one that lands exactly on
            // the atoms (the boundary case of the neighbour window).
            let shifted: Vec<f32> = s.atoms.iter().map(|&z| (ret + discount * z as f64) as f32).collect();
            let on_atoms: Vec<f32> = (0..51).map(|j| s.atoms[(j + atom_on_support) % 51]).collect();
            for sup in [&shifted, &on_atoms] {
                let sparse = s.project(sup, &dist);
                let dense = dense_projection(&s, sup, &dist);
                let sparse_bits: Vec<u32> = sparse.iter().map(|v| v.to_bits()).collect();
                let dense_bits: Vec<u32> = dense.iter().map(|v| v.to_bits()).collect();
                proptest::prop_assert_eq!(sparse_bits, dense_bits);
            }
        }
    }

    #[test]
    fn greedy_action_uses_expected_value() {
        let s = C51Support::new(-1.0, 1.0, 3);
        let probs = [0.5f32, 0.0, 0.5, 0.0, 0.2, 0.8];
        assert_eq!(s.greedy_action(&probs), 1);
    }
}
