//! Fixture `nstep_return.json`: tianshou 0.5.1 compute_nstep_return (spec §3.3, §4A.2).

mod algo_fixture;

use algo_fixture::*;
use serde_json::Value;
use skild_core::algo::nstep::{index_chain_table, nstep_windows};
use skild_core::replay::ring::{RingFill, Rings};

/// Per-slot arrays of a fixture buffer, padded to maxsize.
pub struct FixtureBuffer {
    pub maxsize: usize,
    pub fill: RingFill,
    pub rew: Vec<f32>,
    pub terminated: Vec<bool>,
    pub done: Vec<bool>,
}

pub fn fixture_buffer(b: &Value) -> FixtureBuffer {
    let maxsize = b["maxsize"].as_u64().unwrap() as usize;
    let len = b["len"].as_u64().unwrap() as usize;
    let ptr = b["insertion_pointer"].as_u64().unwrap() as usize % maxsize;
    let mut rew = f32s(&b["rew"]);
    let mut terminated = bools(&b["terminated"]);
    let mut truncated = bools(&b["truncated"]);
    rew.resize(maxsize, 0.0);
    terminated.resize(maxsize, false);
    truncated.resize(maxsize, false);
    let done = terminated
        .iter()
        .zip(&truncated)
        .map(|(a, b)| *a || *b)
        .collect();
    FixtureBuffer {
        maxsize,
        fill: RingFill {
            len,
            insertion_pointer: ptr,
        },
        rew,
        terminated,
        done,
    }
}

#[test]
fn nstep_return_all_cases_match_reference() {
    let fx = load("nstep_return.json");
    let tol = Tol::from_json(&fx["tolerances"]["returns"]);
    assert_eq!(fx["tolerances"]["integers"], "exact");
    let cases_in = fx["inputs"]["cases"].as_array().unwrap();
    let cases_out = fx["outputs"]["cases"].as_array().unwrap();
    assert_eq!(cases_in.len(), 5);
    for (cin, cout) in cases_in.iter().zip(cases_out) {
        let label = cin["label"].as_str().unwrap();
        assert_eq!(cout["label"], label);
        let buf = fixture_buffer(&cin["buffer"]);
        let rings = Rings::new(buf.maxsize, vec![buf.fill], &buf.done).unwrap();
        let samples = usizes(&cin["sample_indices"]);
        let n = cin["n_step"].as_u64().unwrap() as usize;
        let gamma = cin["gamma"].as_f64().unwrap();
        let q = f32s(&cin["q_target_at_slot"]);
        let windows = nstep_windows(&rings, &buf.rew, &buf.terminated, &samples, n, gamma);

        let want_chain: Vec<Vec<usize>> = rows(&cout["nstep_index_chain"], usizes);
        assert_eq!(
            index_chain_table(&windows),
            want_chain,
            "{label}: nstep_index_chain"
        );
        let masks: Vec<bool> = windows.iter().map(|w| w.bootstrap_mask).collect();
        assert_eq!(
            masks,
            bools(&cout["value_mask_at_window_end"]),
            "{label}: value_mask_at_window_end"
        );
        let returns: Vec<f64> = windows
            .iter()
            .map(|w| w.value(q[w.last()] as f64))
            .collect();
        assert_close(
            &format!("{label}: returns"),
            &returns,
            &f64s(&cout["returns"]),
            tol,
        );
    }
}
