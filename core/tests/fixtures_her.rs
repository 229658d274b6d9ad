//! Fixture `her_relabel.json`: lower HER for factor policies 0, 1, 2 on a 2-env buffer with
//! injected random draws, including the priority raise (spec §3.4, §2.6).

mod algo_fixture;

use algo_fixture::*;
use serde_json::Value;
use skild_core::algo::goal::{GoalLayout, SkillGoal};
use skild_core::algo::her::{relabel, HerConfig, HerSlots};
use skild_core::algo::pser::{PserConfig, PserState};
use skild_core::algo::rewards::valid_counts;
use skild_core::replay::per::PrioritizedSampler;
use skild_core::replay::ring::{RingFill, Rings};
use skild_envs::Graph;

fn transpose(t: &[Vec<usize>]) -> Vec<Vec<usize>> {
    if t.is_empty() {
        return vec![];
    }
    (0..t[0].len())
        .map(|k| t.iter().map(|c| c[k]).collect())
        .collect()
}

#[test]
fn her_relabel_all_cases_match_reference() {
    let fx = load("her_relabel.json");
    let inp = &fx["inputs"];
    let tols = &fx["tolerances"];
    assert_eq!(tols["goals_counters_indices"], "exact");
    let n = inp["N"].as_u64().unwrap() as usize;
    let layout = GoalLayout {
        n,
        k: inp["K"].as_u64().unwrap() as usize,
    };
    let sub = inp["sub_buffer_size"].as_u64().unwrap() as usize;
    let envs = inp["num_envs"].as_u64().unwrap() as usize;
    let cap = sub * envs;
    let slot_list = usizes(&inp["slots"]);
    let ps = &inp["per_slot"];
    // Scatter per-slot fixture arrays (ordered as `slots`) into global-slot arrays.
    let scatter = |v: &Value| -> Vec<Value> {
        let mut out = vec![Value::Null; cap];
        for (s, x) in slot_list.iter().zip(v.as_array().unwrap()) {
            out[*s] = x.clone();
        }
        out
    };
    let mut done = vec![false; cap];
    let mut fills = vec![
        RingFill {
            len: 0,
            insertion_pointer: 0
        };
        envs
    ];
    for (pos, &s) in slot_list.iter().enumerate() {
        done[s] =
            ps["terminated"][pos].as_bool().unwrap() || ps["truncated"][pos].as_bool().unwrap();
        let r = s / sub;
        fills[r].len += 1;
        fills[r].insertion_pointer = (s % sub + 1) % sub;
    }
    let rings = Rings::new(sub, fills, &done).unwrap();
    let graphs: Vec<Graph> = scatter(&ps["graph"])
        .iter()
        .map(|g| match g {
            Value::Null => Graph::empty(n),
            g => Graph::from_matrix(&rows(g, |r| bools(r).into_iter().map(i64::from).collect()))
                .unwrap(),
        })
        .collect();
    let stored_idx: Vec<Vec<usize>> = rows(&ps["graph_count_idx"], usizes);
    for (pos, &s) in slot_list.iter().enumerate() {
        let from_graph: Vec<usize> = graphs[s].rows().iter().map(|r| *r as usize).collect();
        assert_eq!(
            from_graph, stored_idx[pos],
            "slot {s}: graph_count_idx equals the graph's row bits"
        );
    }
    let desired_rows: Vec<Vec<f32>> = rows(&ps["desired_goal"], f32s);
    let mut desired = vec![
        SkillGoal {
            row: skild_envs::GraphRow {
                factor: 0,
                parents: 0
            },
            z: 0
        };
        cap
    ];
    for (pos, &s) in slot_list.iter().enumerate() {
        desired[s] = layout.decode(&desired_rows[pos]).unwrap();
    }
    let mut option_choice = vec![0usize; cap];
    for (pos, &s) in slot_list.iter().enumerate() {
        option_choice[s] = ps["option_choice"][pos].as_u64().unwrap() as usize;
    }
    let counters = f32s(&ps["obs_next_reached_graph_counter"]);
    let td = f32s(&ps["pser_td_error"]);
    let raw: Vec<Vec<i64>> = rows(&inp["raw_graph_count"], i64s);
    let valid = valid_counts(&raw, 20);
    let want_valid: Vec<Vec<u64>> = rows(&inp["valid_graph_count"], |r| {
        i64s(r).into_iter().map(|x| x as u64).collect()
    });
    assert_eq!(
        valid, want_valid,
        "valid_graph_count derived from raw counts"
    );
    let samples = usizes(&inp["sample_indices"]);
    let slots = HerSlots {
        rings: &rings,
        graphs: &graphs,
        option_choice: &option_choice,
        desired: &desired,
    };
    let cfg = HerConfig {
        horizon: inp["T"].as_u64().unwrap() as usize,
        ..Default::default()
    };
    let pser_cfg = PserConfig::default();

    let cases_in = inp["cases"].as_array().unwrap();
    let cases_out = fx["outputs"]["cases"].as_array().unwrap();
    assert_eq!(cases_in.len(), 3);
    for (cin, cout) in cases_in.iter().zip(cases_out) {
        let policy = cin["policy_idx"].as_u64().unwrap() as usize;
        let label = format!("policy {policy}");
        let mut pser = PserState::new(cap);
        for (pos, &s) in slot_list.iter().enumerate() {
            pser.td_error[s] = td[pos];
        }
        pser.td_mean.mean[0] = inp["td_error_running_mean"].as_f64().unwrap();
        let before = &cin["policy_tree_before"];
        let mut tree = PrioritizedSampler::new(cap, pser_cfg.alpha, 0.4);
        for (pos, &s) in slot_list.iter().enumerate() {
            let w = before["policy_tree_weight"][pos].as_f64().unwrap();
            assert_eq!(w, 1.0, "fixture starts from max-priority slots");
            tree.init_slot(s);
        }
        let injected = f64s(&cin["injected_draws"]);
        let mut used = Vec::new();
        let mut it = injected.iter();
        let result = relabel(
            &slots,
            &samples,
            policy,
            &valid,
            Some(&pser),
            &cfg,
            &mut || {
                let u = *it.next().expect("fixture has enough draws");
                used.push(u);
                u
            },
        );
        let logged: Vec<f64> = cout["draw_log"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|c| f64s(&c["values"]))
            .collect();
        assert_eq!(
            used, logged,
            "{label}: draws consumed in the reference order"
        );

        assert_eq!(
            transpose(&result.sample_windows),
            rows(&cout["windows_horizon_by_sample"], usizes),
            "{label}: windows"
        );
        let altered: Vec<Vec<usize>> = result.groups.iter().map(|g| g.window.clone()).collect();
        assert_eq!(
            transpose(&altered),
            rows(&cout["altered_indices"], usizes),
            "{label}: altered_indices"
        );

        let mut goals = desired.clone();
        for (s, g) in result.goal_overrides() {
            goals[s] = g;
        }
        let goal_rows: Vec<Vec<f64>> = slot_list
            .iter()
            .map(|&s| layout.encode(goals[s]).into_iter().map(f64::from).collect())
            .collect();
        let exact = Tol { abs: 0.0, rel: 0.0 };
        assert_close_2d(
            &format!("{label}: desired_goal_after"),
            &goal_rows,
            &rows(&cout["desired_goal_after"], f64s),
            exact,
        );
        assert_close_2d(
            &format!("{label}: obs_next_desired_goal_after"),
            &goal_rows,
            &rows(&cout["obs_next_desired_goal_after"], f64s),
            exact,
        );

        let mut idx: Vec<usize> = (0..cap).map(|s| graphs[s].row(policy) as usize).collect();
        for &(s, c) in &result.count_idx_overrides {
            idx[s] = c as usize;
        }
        let idx_after: Vec<usize> = slot_list.iter().map(|&s| idx[s]).collect();
        assert_eq!(
            idx_after,
            usizes(&cout["graph_count_idx_policy_factor_after"]),
            "{label}: graph_count_idx"
        );

        let mut counter = vec![0.0f32; cap];
        for (pos, &s) in slot_list.iter().enumerate() {
            counter[s] = counters[pos];
        }
        for &(s, c) in &result.counter_overrides {
            counter[s] = c;
        }
        let counter_after: Vec<f64> = slot_list.iter().map(|&s| counter[s] as f64).collect();
        assert_close(
            &format!("{label}: obs_next_reached_graph_counter_after"),
            &counter_after,
            &f64s(&cout["obs_next_reached_graph_counter_after"]),
            exact,
        );

        let (ups, prios): (Vec<usize>, Vec<f64>) = result.priority_updates.iter().copied().unzip();
        tree.update(&ups, &prios);
        let stored: Vec<f64> = slot_list.iter().map(|&s| tree.stored(s)).collect();
        assert_close(
            &format!("{label}: policy_tree_weight_after"),
            &stored,
            &f64s(&cout["policy_tree_weight_after"]),
            Tol::from_json(&tols["policy_tree_weight_after"]),
        );
        assert_close(
            &format!("{label}: max_prio"),
            &[tree.max_prio()],
            &[cout["max_prio"].as_f64().unwrap()],
            Tol::from_json(&tols["max_prio"]),
        );
        assert_close(
            &format!("{label}: min_prio"),
            &[tree.min_prio()],
            &[cout["min_prio"].as_f64().unwrap()],
            Tol::from_json(&tols["min_prio"]),
        );
    }

    // Relabelling never mutates the store, so "restoring" is the identity on the inputs.
    let out = &fx["outputs"];
    assert_eq!(
        rows(&out["restored_desired_goal"], f32s),
        desired_rows,
        "restored_desired_goal"
    );
    assert_eq!(
        f32s(&out["restored_obs_next_reached_graph_counter"]),
        counters,
        "restored counters"
    );
}
