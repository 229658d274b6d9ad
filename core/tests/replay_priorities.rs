//! Priority trees of the lower replay: P ∝ p^α sampling, tianshou IS weights, max priority for
//! new slots, PSER + graph-count policy priorities (spec §2.6).

mod replay_support;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use replay_support::*;

#[test]
fn dynamics_sampling_follows_stored_priorities_and_is_weights_follow_tianshou() {
    let mut st = store(400, 2);
    st.ingest(&batch_of(
        1,
        &[stream(0, 0, 60, 5, 30, 1), stream(1, 0, 40, 4, 1000, 2)].concat(),
    ))
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // Give the sampled slots very different errors, several times.
    for round in 0..5 {
        let d = st.sample_dynamics(32, &mut rng).unwrap();
        let errors: Vec<Vec<f32>> = (0..32)
            .map(|k| {
                (0..18)
                    .map(|v| ((k * 7 + v + round) % 13) as f32 * 0.3)
                    .collect()
            })
            .collect();
        st.update_dynamics_priorities(&d.sampled, &errors).unwrap();
    }
    let tree = st.dynamics_tree().clone();
    let total = tree.total();
    let draws = 100_000;
    let mut freq = vec![0usize; st.num_slots()];
    for _ in 0..draws / 1000 {
        let d = st.sample_dynamics(1000, &mut rng).unwrap();
        for &s in &d.sampled.slots {
            freq[s] += 1;
        }
        // IS weights: (min_batch p^α / p^α)^β with β = 0.4.
        let min = d
            .sampled
            .slots
            .iter()
            .map(|&s| tree.stored(s))
            .fold(f64::INFINITY, f64::min);
        for (&s, &w) in d.sampled.slots.iter().zip(&d.weights) {
            let want = (min / tree.stored(s)).powf(0.4);
            assert!(
                (w as f64 - want).abs() < 1e-6,
                "slot {s}: weight {w} vs {want}"
            );
        }
    }
    let mut checked = 0;
    for (s, &f) in freq.iter().enumerate() {
        let p = tree.stored(s) / total;
        if tree.stored(s) == 0.0 {
            assert_eq!(f, 0, "unwritten slot {s} sampled");
            continue;
        }
        let sd = (p * (1.0 - p) / draws as f64).sqrt();
        let got = f as f64 / draws as f64;
        assert!(
            (got - p).abs() < 5.0 * sd + 1e-9,
            "slot {s}: freq {got} vs {p}"
        );
        checked += 1;
    }
    assert_eq!(checked, 100);
}

#[test]
fn new_slots_get_the_max_priority_of_every_tree() {
    let mut st = store(200, 2);
    st.ingest(&batch_of(1, &stream(0, 0, 60, 5, 1000, 3)))
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let d = st.sample_dynamics(8, &mut rng).unwrap();
    st.update_dynamics_priorities(&d.sampled, &vec![vec![4.0; 18]; 8])
        .unwrap();
    for i in 0..6 {
        let b = st.sample_policy(i, 8, &mut rng).unwrap();
        st.update_policy_priorities(i, &b.sampled, &[3.0; 8])
            .unwrap();
    }
    let slot = st
        .ingest(&batch_of(1, &stream(1, 0, 1, 5, 1000, 3)))
        .unwrap()[0];
    let dt = st.dynamics_tree();
    assert!(dt.max_prio() > 1.0);
    assert!((dt.stored(slot) - dt.max_prio().powf(0.6)).abs() < 1e-9);
    for i in 0..6 {
        let t = st.policy_tree(i);
        assert!(
            (t.stored(slot) - t.max_prio().powf(0.4)).abs() < 1e-9,
            "tree {i}"
        );
        assert_eq!(st.pser(i).td_error[slot], 0.0);
    }
}

#[test]
fn policy_priorities_are_pser_decayed_and_graph_count_weighted() {
    let mut st = store(600, 1);
    let steps = stream(0, 0, 300, 6, 1000, 5);
    st.ingest(&batch_of(1, &steps)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let i = 2;
    let b = st.sample_policy(i, 1, &mut rng).unwrap();
    let t = b.sampled.slots[0];
    let before = st.policy_tree(i).clone();
    let delta = 1.5f32;
    st.update_policy_priorities(i, &b.sampled, &[delta])
        .unwrap();
    // μ_i: zero-initialised window of 20 000 batch means.
    let mu = delta as f64 / 20_000.0;
    let weight = |s: usize| {
        let c = st.valid_count(i, st.graph(s).row(i));
        assert!(c > 0, "rows are frequent enough to be valid");
        1.0 / c as f64
    };
    let prio = |e: f64, w: f64| (2.0 * e * w / mu + w + 1e-30).powf(0.4);
    assert!((st.policy_tree(i).stored(t) - prio(delta as f64, weight(t))).abs() < 1e-9);
    // Earlier steps of the same segment get δ·0.4^k (k ≤ 5); others are untouched.
    let ring = st.ring_slots(0);
    let pos = ring.iter().position(|&s| s == t).unwrap();
    let mut k = 1;
    while k <= 5 && pos >= k && !st.is_segment_end(ring[pos - k]) {
        let s = ring[pos - k];
        let e = (delta as f64 * 0.4f64.powi(k as i32)) as f32 as f64;
        assert!((st.pser(i).td_error[s] as f64 - e).abs() < 1e-6);
        assert!(
            (st.policy_tree(i).stored(s) - prio(e, weight(s))).abs() < 1e-9,
            "k = {k}"
        );
        k += 1;
    }
    if pos >= k {
        assert_eq!(
            st.policy_tree(i).stored(ring[pos - k]),
            before.stored(ring[pos - k]),
            "previous segment untouched"
        );
    }
}
