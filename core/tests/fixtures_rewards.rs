//! Fixture `skild_rewards.json`: lower reward with sticky counter, DIAYN term and adaptive gate
//! (spec §3.2) and the upper novelty reward (spec §3.1).

mod algo_fixture;

use algo_fixture::*;
use serde_json::Value;
use skild_core::algo::goal::GoalLayout;
use skild_core::algo::rewards::{
    diayn_log_q_plus_log_k, factor_slice_padded, lower_reward, reached_graph, row_novelty,
    step_novelty, valid_counts, AdaptiveDiaynGate, LowerRewardConfig,
};
use skild_envs::{Graph, GraphRow};

/// Parent bit list [b_0, …, b_N] → bits.
fn parents_bits(v: &Value) -> u32 {
    i64s(v)
        .iter()
        .enumerate()
        .map(|(j, b)| (*b as u32) << j)
        .sum()
}

fn graph_of(v: &Value) -> Graph {
    let m: Vec<Vec<i64>> = rows(v, |r| bools(r).into_iter().map(i64::from).collect());
    Graph::from_matrix(&m).unwrap()
}

#[test]
fn lower_and_upper_rewards_match_reference() {
    let fx = load("skild_rewards.json");
    let inp = &fx["inputs"];
    let out = &fx["outputs"];
    let tols = &fx["tolerances"];
    let n = inp["N"].as_u64().unwrap() as usize;
    let k = inp["K"].as_u64().unwrap() as usize;
    let layout = GoalLayout { n, k };
    assert_eq!(
        layout.graph_size(),
        inp["graph_onehot_size"].as_u64().unwrap() as usize
    );
    let cfg = LowerRewardConfig {
        timeout: inp["T"].as_u64().unwrap() as usize,
        num_classes: k,
        ..Default::default()
    };

    // Adaptive gate from reached statistics.
    let ad = &inp["adaptive"];
    let history: Vec<GraphRow> = rows(&ad["history_graphs"], |g| GraphRow {
        factor: g["factor"].as_u64().unwrap() as u8,
        parents: parents_bits(&g["parents"]),
    });
    let mut gate = AdaptiveDiaynGate::new(0.75, 200);
    for (row, flags) in history
        .iter()
        .zip(ad["reached_flags_per_history_graph"].as_array().unwrap())
    {
        for f in bools(flags) {
            gate.record(*row, f);
        }
    }
    let extra = &ad["extra_graph_not_in_history"];
    let extra_row = GraphRow {
        factor: extra["factor"].as_u64().unwrap() as u8,
        parents: parents_bits(&extra["parents"]),
    };
    for f in bools(&extra["reached_flags"]) {
        gate.record(extra_row, f);
    }
    gate.update_schedules(&history);
    let tol_a = Tol::from_json(&tols["a_g"]);
    let a_hist: Vec<f64> = history.iter().map(|r| gate.a_g(*r)).collect();
    assert_close(
        "a_g_per_history_graph",
        &a_hist,
        &f64s(&out["a_g_per_history_graph"]),
        tol_a,
    );
    assert_close(
        "a_g_graph_not_in_history",
        &[gate.a_g(extra_row)],
        &[out["a_g_graph_not_in_history"].as_f64().unwrap()],
        tol_a,
    );

    // Lower rewards of 16 transitions.
    let lb = &inp["lower_batch"];
    let lo = &out["lower"];
    let desired: Vec<Vec<f32>> = rows(&lb["desired_goal"], f32s);
    let achieved: Vec<Vec<f32>> = rows(&lb["achieved_goal"], f32s);
    let desired_parents: Vec<u32> = rows(&lb["desired_parents"], parents_bits);
    let achieved_parents: Vec<u32> = rows(&lb["achieved_parents"], parents_bits);
    let logits: Vec<Vec<f32>> = rows(&lb["discriminator_logits"], f32s);
    let obs_next: Vec<Vec<f32>> = rows(&lb["obs_next"], f32s);
    let counter = f32s(&lb["obs_next_reached_graph_counter"]);
    let z = usizes(&lb["z"]);
    let factor = usizes(&lb["factor"]);
    let lens = usizes(&inp["factor_onehot_len"]);
    let offsets: Vec<usize> = lens
        .iter()
        .scan(0, |acc, l| {
            let o = *acc;
            *acc += l;
            Some(o)
        })
        .collect();
    let pad = inp["L_padded"].as_u64().unwrap() as usize;
    let (mut scales, mut lq, mut reached, mut rew, mut disc_graph, mut disc_slice) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for b in 0..desired.len() {
        let dg = layout.decode(&desired[b]).unwrap();
        let ag = layout.decode(&achieved[b]).unwrap();
        assert_eq!(
            (dg.row.factor as usize, dg.row.parents, dg.z),
            (factor[b], desired_parents[b], z[b]),
            "row {b}: goal layout"
        );
        assert_eq!(
            ag.row.parents, achieved_parents[b],
            "row {b}: achieved layout"
        );
        let a = gate.a_g(dg.row);
        let l = diayn_log_q_plus_log_k(&logits[b], dg.z);
        scales.push(a);
        lq.push(l);
        reached.push(reached_graph(dg.row.parents, ag.row.parents));
        rew.push(lower_reward(counter[b], a, l, &cfg));
        let mut graph_part = vec![0.0; layout.graph_size()];
        layout.encode_graph_into(dg.row, &mut graph_part);
        disc_graph.push(graph_part.into_iter().map(f64::from).collect::<Vec<_>>());
        disc_slice.push(
            factor_slice_padded(&obs_next[b], &offsets, &lens, factor[b], pad)
                .into_iter()
                .map(f64::from)
                .collect::<Vec<_>>(),
        );
    }
    assert_close(
        "lower.adaptive_scale_per_row",
        &scales,
        &f64s(&lo["adaptive_scale_per_row"]),
        tol_a,
    );
    assert_close(
        "lower.log_q_plus_log_K",
        &lq,
        &f64s(&lo["log_q_plus_log_K"]),
        Tol::from_json(&tols["log_q_plus_log_K"]),
    );
    assert_eq!(reached, bools(&lo["reached_graph"]), "lower.reached_graph");
    assert_close(
        "lower.reward",
        &rew,
        &f64s(&lo["reward"]),
        Tol::from_json(&tols["reward"]),
    );
    let exact = Tol { abs: 0.0, rel: 0.0 };
    assert_close_2d(
        "lower.discriminator_input_graph",
        &disc_graph,
        &rows(&lo["discriminator_input_graph"], f64s),
        exact,
    );
    assert_close_2d(
        "lower.discriminator_input_next_state_slice",
        &disc_slice,
        &rows(&lo["discriminator_input_next_state_slice"], f64s),
        exact,
    );

    // Upper novelty reward per step.
    let up = &inp["upper"];
    let uo = &out["upper"];
    let raw: Vec<Vec<i64>> = rows(&up["raw_graph_count"], i64s);
    let valid = valid_counts(&raw, up["count_threshold"].as_i64().unwrap());
    let want_valid: Vec<Vec<u64>> = rows(&uo["valid_graph_count"], |r| {
        i64s(r).into_iter().map(|x| x as u64).collect()
    });
    assert_eq!(valid, want_valid, "upper.valid_graph_count");
    let power = up["power"].as_f64().unwrap();
    let graphs: Vec<Graph> = rows(&up["graphs"], graph_of);
    let idx: Vec<Vec<usize>> = graphs
        .iter()
        .map(|g| g.rows().iter().map(|r| *r as usize).collect())
        .collect();
    assert_eq!(
        idx,
        rows(&uo["graph_count_idx"], usizes),
        "upper.graph_count_idx"
    );
    let tol_u = Tol::from_json(&tols["upper"]);
    let per_step: Vec<f64> = graphs
        .iter()
        .map(|g| step_novelty(&valid, g, power))
        .collect();
    assert_close(
        "upper.per_step_reward",
        &per_step,
        &f64s(&uo["per_step_reward"]),
        tol_u,
    );
    assert_close(
        "upper.per_step_reward_from_graph",
        &per_step,
        &f64s(&uo["per_step_reward_from_graph"]),
        tol_u,
    );
    let f1: Vec<f64> = graphs
        .iter()
        .map(|g| row_novelty(&valid, 1, g.row(1), power))
        .collect();
    assert_close(
        "upper.factor1_only_reward",
        &f1,
        &f64s(&uo["factor1_only_reward"]),
        tol_u,
    );
}
