//! The reference `DynamicsGrad` (SkiLD `Causal/grad.py`) reproduced on its own trained weights:
//! `shared/fixtures/pcmi_graph.json` + `pcmi_dynamics_weights.safetensors` (spec §2.1).
//!
//! Weight-name mapping reference → ours: identity for every parameter
//! (`saz_feature_{weights,biases}.{0,1}`, `attns.0.{query,key,value,proj}_weight`,
//! `attns.0.post_fc_{weights,biases}.{0,1}`, `predictor_{weights,biases}.0`, same shapes);
//! the buffers `attns.0.{q,k}_pos_enc.pe_first_rows` are not loaded — the model computes the
//! sinusoidal encoding, checked against them here.

mod common;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use serde_json::Value;
use skild_core::dynamics::model::positional_encoding;
use skild_core::dynamics::pcmi::{graphs_from_nll, GraphThresholds};
use skild_core::dynamics::{
    infer_graphs, DynamicsBatch, DynamicsConfig, DynamicsModel, TokenLayout, TokenMask,
};

struct Fixture {
    json: Value,
    layout: TokenLayout,
    model: DynamicsModel,
    obs: Vec<u8>,
    actions: Vec<u8>,
    next_obs: Vec<u8>,
}

fn f64s(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(f64s).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        Value::Bool(b) => vec![*b as u8 as f64],
        other => panic!("unexpected {other}"),
    }
}

fn load() -> Fixture {
    let json = common::fixture_json("pcmi_graph.json");
    let inputs = &json["inputs"];
    let nvecs: Vec<Vec<usize>> = inputs["factor_nvec"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            f.as_array()
                .unwrap()
                .iter()
                .map(|n| n.as_u64().unwrap() as usize)
                .collect()
        })
        .collect();
    let layout = TokenLayout::from_nvecs(&nvecs, inputs["num_actions"].as_u64().unwrap() as usize);
    let c = &inputs["config"];
    let dims = |v: &Value| {
        v.as_array()
            .unwrap()
            .iter()
            .map(|d| d.as_u64().unwrap() as usize)
            .collect::<Vec<_>>()
    };
    let cfg = DynamicsConfig {
        feature_fc_dims: dims(&c["feature_fc_dims"]),
        attn_dim: c["attn"]["attn_dim"].as_u64().unwrap() as usize,
        num_heads: c["attn"]["num_heads"].as_u64().unwrap() as usize,
        attn_out_dim: c["attn"]["attn_out_dim"].as_u64().unwrap() as usize,
        post_fc_dims: dims(&c["attn"]["post_fc_dims"]),
        predictor_fc_dims: dims(&c["predictor_fc_dims"]),
        cmi_threshold: c["cmi_threshold"].as_f64().unwrap() as f32,
        classification_correct_threshold: c["classification_correct_threshold"].as_f64().unwrap()
            as f32,
        ..DynamicsConfig::default()
    };
    let path = common::shared_dir()
        .join("fixtures")
        .join(inputs["weights_file"].as_str().unwrap());
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &Device::Cpu).unwrap();
    let pe_rows = vb
        .pp("attns.0.q_pos_enc")
        .get((4, 1, 32), "pe_first_rows")
        .unwrap();
    let pe_ref: Vec<f32> = pe_rows.flatten_all().unwrap().to_vec1().unwrap();
    for (a, b) in positional_encoding(4, 32).iter().zip(&pe_ref) {
        assert!(
            (a - b).abs() < 1e-6,
            "positional encoding {a} vs reference {b}"
        );
    }
    let model = DynamicsModel::new(vb, &cfg, &layout).unwrap();

    let tr = &inputs["transitions"];
    let obs: Vec<u8> = f64s(&tr["factor_values"])
        .iter()
        .map(|&x| x as u8)
        .collect();
    let actions: Vec<u8> = f64s(&tr["act"]).iter().map(|&x| x as u8).collect();
    // obs_next is given as the flat one-hot: decode each variable's block.
    let flat = f64s(&tr["obs_next"]);
    let d: usize = layout.factor_dims.iter().sum();
    let mut next_obs = vec![];
    for row in flat.chunks(d) {
        let mut off = 0;
        for &card in &layout.var_card {
            let block = &row[off..off + card];
            next_obs.push(block.iter().position(|&x| x == 1.0).unwrap() as u8);
            off += card;
        }
    }
    assert_eq!(next_obs.len(), obs.len());
    Fixture {
        json,
        layout,
        model,
        obs,
        actions,
        next_obs,
    }
}

fn assert_close(what: &str, got: &[f32], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= tol,
            "{what}[{k}]: got {g}, reference {w}"
        );
    }
}

#[test]
fn reference_weights_reproduce_nlls_cmi_flags_and_graphs() {
    let fx = load();
    let batch = DynamicsBatch {
        obs: &fx.obs,
        actions: &fx.actions,
        next_obs: &fx.next_obs,
    };
    let thresholds = GraphThresholds {
        cmi: 0.02,
        correct: 0.05,
    };
    let inf = infer_graphs(&fx.model, &batch, thresholds).unwrap();
    let out = &fx.json["outputs"];
    assert_close("nll_full", &inf.nll_full, &f64s(&out["nll_full"]), 1e-4);
    assert_close(
        "nll_masked_by_input",
        &inf.nll_masked,
        &f64s(&out["nll_masked_by_input"]),
        1e-4,
    );
    assert_close("cmi_factor", &inf.cmi, &f64s(&out["cmi_factor"]), 1e-4);
    let flags = |v: &Vec<bool>| v.iter().map(|&b| b as u8 as f64).collect::<Vec<_>>();
    assert_eq!(
        flags(&inf.pred_correct),
        f64s(&out["pred_correct"]),
        "pred_correct"
    );
    assert_eq!(flags(&inf.changed), f64s(&out["changed"]), "changed");
    let graphs: Vec<f64> = inf
        .graphs
        .iter()
        .flat_map(|g| g.to_matrix().into_iter().flatten().map(|b| b as f64))
        .collect();
    assert_eq!(graphs, f64s(&out["graph"]), "graph");
}

#[test]
fn batched_masked_inference_equals_one_forward_per_transition_and_mask() {
    let fx = load();
    let (layout, dev) = (&fx.layout, Device::Cpu);
    let (n, t, v) = (layout.num_factors, layout.num_tokens(), layout.num_vars());
    // The fixture's 10 transitions plus every action from a few more states.
    let (mut obs, mut actions, mut next_obs) =
        (fx.obs.clone(), fx.actions.clone(), fx.next_obs.clone());
    for s in 0..6u8 {
        for a in 0..4u8 {
            obs.extend([s % 3, s % 2, s / 2 % 2, (s / 2) % 2, (s + a) % 3]);
            next_obs.extend([
                (s + 1) % 3,
                s % 2,
                (s / 2 + a) % 2,
                (s / 2) % 2,
                (s + 2 * a) % 3,
            ]);
            actions.push(a);
        }
    }
    let batch = DynamicsBatch {
        obs: &obs,
        actions: &actions,
        next_obs: &next_obs,
    };
    let thresholds = GraphThresholds {
        cmi: 0.02,
        correct: 0.05,
    };
    let batched = infer_graphs(&fx.model, &batch, thresholds).unwrap();
    for s in 0..batch.len() {
        let one = DynamicsBatch {
            obs: &obs[s * v..(s + 1) * v],
            actions: &actions[s..s + 1],
            next_obs: &next_obs[s * v..(s + 1) * v],
        };
        let (mut tok, mut tgt) = (vec![], vec![]);
        layout.encode_tokens(one.obs, one.actions, &mut tok);
        layout.encode_targets(one.next_obs, &mut tgt);
        let tokens = Tensor::from_vec(tok, (1, t, layout.token_dim), &dev).unwrap();
        let targets = Tensor::from_vec(tgt, (1, v, layout.var_longest), &dev).unwrap();
        let mut nll = vec![];
        for pass in std::iter::once(None).chain((0..t).map(Some)) {
            let mask = TokenMask::single(n, t, pass, &dev).unwrap();
            let logits = fx.model.forward(&tokens, &mask).unwrap();
            let ce = fx
                .model
                .cross_entropy(&fx.model.log_probs(&logits).unwrap(), &targets)
                .unwrap();
            nll.extend(ce.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        }
        let single = graphs_from_nll(layout, &one, &nll, thresholds);
        assert_eq!(single.graphs[0], batched.graphs[s], "transition {s}");
        for (a, b) in single
            .nll_masked
            .iter()
            .zip(&batched.nll_masked[s * v * t..(s + 1) * v * t])
        {
            assert!(
                (a - b).abs() < 1e-5,
                "transition {s}: masked NLL {a} vs batched {b}"
            );
        }
    }
}

#[test]
fn rethresholding_the_same_cmi_matches_inference_at_that_threshold() {
    let fx = load();
    let batch = DynamicsBatch {
        obs: &fx.obs,
        actions: &fx.actions,
        next_obs: &fx.next_obs,
    };
    let at = |cmi| GraphThresholds { cmi, correct: 0.05 };
    let base = infer_graphs(&fx.model, &batch, at(0.02)).unwrap();
    let mut fewer_edges = false;
    for eps in [0.0, 0.02, 0.05, 0.3, f32::INFINITY] {
        let direct = infer_graphs(&fx.model, &batch, at(eps)).unwrap();
        for s in 0..batch.len() {
            let g = base.graph_at(s, at(eps));
            assert_eq!(g, direct.graphs[s], "transition {s} at ε {eps}");
            // A higher threshold only removes edges.
            if eps >= 0.02 {
                for (&hi, &lo) in g.rows().iter().zip(base.graphs[s].rows()) {
                    assert_eq!(hi & !lo, 0, "transition {s}: an edge appeared at ε {eps}");
                    fewer_edges |= lo & !hi != 0;
                }
            }
        }
    }
    assert!(fewer_edges, "ε = ∞ leaves only the post-rule rows");
    // Another correctness threshold: the same as inferring with it.
    let mut tightened = false;
    for correct in [0.0, 0.01, 0.05, 0.5, f32::INFINITY] {
        let th = GraphThresholds { cmi: 0.02, correct };
        let direct = infer_graphs(&fx.model, &batch, th).unwrap();
        for s in 0..batch.len() {
            let g = base.graph_at(s, th);
            assert_eq!(g, direct.graphs[s], "transition {s} at correct {correct}");
            for (&now, &was) in g.rows().iter().zip(base.graphs[s].rows()) {
                tightened |= correct < 0.05 && was != 0 && now == 0;
            }
        }
    }
    assert!(
        tightened,
        "a correctness threshold of 0 makes every changed row unreliable"
    );
}
