//! Generalised advantage estimation over an upper (skill-decision) rollout (spec §2.5, §4A.4),
//! as tianshou 0.5.1 `compute_episodic_return`:
//!
//! δ_t = r_t + γ·[¬terminated_t]·V(s'_t) − V(s_t),  A_t = δ_t + γλ·[¬end_t]·A_{t+1},  R_t = A_t + V(s_t)
//!
//! where end_t = terminated ∨ truncated ∨ (t is the unfinished last row of its buffer). A truncated
//! or unfinished row therefore still bootstraps from V(s'_t) but does not pass advantage backwards.

/// Advantages and returns of one rollout, both (rows,).
#[derive(Debug, Clone, PartialEq)]
pub struct Gae {
    /// A_t.
    pub advantage: Vec<f64>,
    /// R_t = A_t + V(s_t) (the value target).
    pub returns: Vec<f64>,
}

/// Episode-end flags end_t = terminated ∨ truncated ∨ unfinished (rows listed in `unfinished`).
pub fn episode_ends(terminated: &[bool], truncated: &[bool], unfinished: &[usize]) -> Vec<bool> {
    let mut end: Vec<bool> = terminated
        .iter()
        .zip(truncated)
        .map(|(a, b)| *a || *b)
        .collect();
    for &u in unfinished {
        if let Some(e) = end.get_mut(u) {
            *e = true;
        }
    }
    end
}

/// GAE over rows in rollout order. All slices have the rollout length.
pub fn gae(
    rew: &[f64],
    v_s: &[f64],
    v_s_next: &[f64],
    terminated: &[bool],
    end: &[bool],
    gamma: f64,
    lambda: f64,
) -> Gae {
    let n = rew.len();
    assert!(
        v_s.len() == n && v_s_next.len() == n && terminated.len() == n && end.len() == n,
        "GAE inputs must all have the rollout length {n}"
    );
    let mut advantage = vec![0.0; n];
    let mut running = 0.0;
    for t in (0..n).rev() {
        let v_next = if terminated[t] { 0.0 } else { v_s_next[t] };
        let delta = rew[t] + gamma * v_next - v_s[t];
        let carry = if end[t] { 0.0 } else { gamma * lambda };
        running = delta + carry * running;
        advantage[t] = running;
    }
    let returns = advantage.iter().zip(v_s).map(|(a, v)| a + v).collect();
    Gae { advantage, returns }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terminated_row_does_not_bootstrap_and_ends_cut_the_trace() {
        let g = gae(
            &[1.0, 1.0, 1.0],
            &[0.0; 3],
            &[10.0; 3],
            &[false, true, false],
            &[false, true, true],
            0.5,
            1.0,
        );
        // Row 2: unfinished, bootstraps: 1 + 0.5·10 = 6. Row 1: terminated: 1. Row 0: 1 + 5 + 0.5·1.
        assert_eq!(g.advantage, vec![6.5, 1.0, 6.0]);
        assert_eq!(
            episode_ends(&[false, true], &[false, false], &[0]),
            vec![true, true]
        );
    }
}
