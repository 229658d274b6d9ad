//! Fixture `c51_nstep_projection.json`: tianshou 0.5.1 C51/Rainbow n-step target, projection and
//! IS-weighted cross-entropy (spec §2.4, §4A.2).

mod algo_fixture;

use algo_fixture::*;
use candle_core::{Device, Tensor};
use serde_json::Value;
use skild_core::algo::c51::{
    cross_entropy_per_sample, taken_action_dist, weighted_loss, BootstrapState, C51Support,
};
use skild_core::algo::nstep::{index_chain_table, nstep_windows};
use skild_core::replay::ring::{RingFill, Rings};
use std::collections::HashMap;

/// id → flattened (actions, atoms) probability table.
fn tables(ids: &Value, probs: &Value) -> HashMap<u64, Vec<f32>> {
    let ids = usizes(ids);
    let probs = probs.as_array().unwrap();
    assert_eq!(ids.len(), probs.len());
    ids.iter()
        .zip(probs)
        .map(|(id, t)| {
            (
                *id as u64,
                t.as_array().unwrap().iter().flat_map(f32s).collect(),
            )
        })
        .collect()
}

#[test]
fn c51_target_and_loss_match_reference() {
    let fx = load("c51_nstep_projection.json");
    let inp = &fx["inputs"];
    let out = &fx["outputs"];
    let tols = &fx["tolerances"];
    let b = &inp["buffer"];
    let maxsize = b["maxsize"].as_u64().unwrap() as usize;
    let fill = RingFill {
        len: b["len"].as_u64().unwrap() as usize,
        insertion_pointer: b["insertion_pointer"].as_u64().unwrap() as usize % maxsize,
    };
    let rew = f32s(&b["rew"]);
    let terminated = bools(&b["terminated"]);
    let done: Vec<bool> = terminated
        .iter()
        .zip(bools(&b["truncated"]))
        .map(|(a, b)| *a || b)
        .collect();
    let act = usizes(&b["act"]);
    let obs_id = usizes(&b["obs_id"]);
    let obs_next_id = usizes(&b["obs_next_id"]);
    let rings = Rings::new(maxsize, vec![fill], &done).unwrap();
    assert_eq!(rings.unfinished(), usizes(&b["unfinished_index"]));

    let support = C51Support::new(
        inp["v_min"].as_f64().unwrap() as f32,
        inp["v_max"].as_f64().unwrap() as f32,
        inp["num_atoms"].as_u64().unwrap() as usize,
    );
    let atoms: Vec<f64> = support.atoms.iter().map(|z| *z as f64).collect();
    assert_close(
        "support",
        &atoms,
        &f64s(&out["support"]),
        Tol {
            abs: 1e-6,
            rel: 0.0,
        },
    );

    let samples = usizes(&inp["sample_indices"]);
    let n = inp["n_step"].as_u64().unwrap() as usize;
    let gamma = inp["gamma"].as_f64().unwrap();
    let windows = nstep_windows(&rings, &rew, &terminated, &samples, n, gamma);
    assert_eq!(
        index_chain_table(&windows),
        rows(&out["nstep_index_chain"], usizes),
        "nstep_index_chain"
    );

    let online = tables(&inp["online_table_ids"], &inp["online_probs"]);
    let target = tables(&inp["target_table_ids"], &inp["target_probs"]);
    let atoms_n = support.num_atoms();
    let mut shifted_all = Vec::new();
    let mut target_all = Vec::new();
    let mut greedy = Vec::new();
    let mut current = Vec::new();
    for w in &windows {
        let t = BootstrapState::SampledNext.slot(w);
        let next_id = obs_next_id[t] as u64;
        let a_star = support.greedy_action(&online[&next_id]);
        greedy.push(a_star);
        let next_dist = &target[&next_id][a_star * atoms_n..(a_star + 1) * atoms_n];
        let shifted = support.shifted(w);
        target_all.push(support.project(&shifted, next_dist));
        shifted_all.push(shifted);
        current.extend_from_slice(&online[&(obs_id[w.chain[0]] as u64)]);
    }
    assert_eq!(
        greedy,
        usizes(&out["greedy_next_act_online"]),
        "greedy_next_act_online"
    );
    let to64 = |rows: &[Vec<f32>]| -> Vec<Vec<f64>> {
        rows.iter()
            .map(|r| r.iter().map(|x| *x as f64).collect())
            .collect()
    };
    assert_close_2d(
        "returns_support",
        &to64(&shifted_all),
        &rows(&out["returns_support"], f64s),
        Tol::from_json(&tols["returns_support"]),
    );
    assert_close_2d(
        "target_dist",
        &to64(&target_all),
        &rows(&out["target_dist"], f64s),
        Tol::from_json(&tols["target_dist"]),
    );

    // Loss through candle: current distribution of the taken action at s_t (online table).
    let dev = Device::Cpu;
    let bsz = samples.len();
    let dist = Tensor::from_vec(current, (bsz, 3, atoms_n), &dev).unwrap();
    let acts: Vec<u32> = samples.iter().map(|s| act[*s] as u32).collect();
    let act_t = Tensor::from_vec(acts, bsz, &dev).unwrap();
    let curr = taken_action_dist(&dist, &act_t).unwrap();
    let tgt: Vec<f32> = target_all.concat();
    let tgt = Tensor::from_vec(tgt, (bsz, atoms_n), &dev).unwrap();
    let ce = cross_entropy_per_sample(&tgt, &curr).unwrap();
    let ce_v: Vec<f64> = ce
        .to_vec1::<f32>()
        .unwrap()
        .into_iter()
        .map(f64::from)
        .collect();
    assert_close(
        "cross_entropy_per_sample",
        &ce_v,
        &f64s(&out["cross_entropy_per_sample"]),
        Tol::from_json(&tols["cross_entropy_per_sample"]),
    );
    let w = Tensor::from_vec(f32s(&inp["is_weight"]), bsz, &dev).unwrap();
    let loss = weighted_loss(&ce, &w).unwrap().to_scalar::<f32>().unwrap() as f64;
    assert_close(
        "loss",
        &[loss],
        &[out["loss"].as_f64().unwrap()],
        Tol::from_json(&tols["loss"]),
    );
}

#[test]
fn window_end_bootstrap_uses_last_slot_of_chain() {
    let done = [false, false, false, false];
    let rings = Rings::new(
        4,
        vec![RingFill {
            len: 4,
            insertion_pointer: 0,
        }],
        &done,
    )
    .unwrap();
    let w = &nstep_windows(&rings, &[0.0; 4], &[false; 4], &[0], 3, 0.9)[0];
    assert_eq!(BootstrapState::SampledNext.slot(w), 0);
    assert_eq!(BootstrapState::WindowEnd.slot(w), 2);
}
