//! Fixture `ppo_gae_loss.json`: GAE, masked-PPO process step and one learn minibatch with
//! gradients after norm clipping (spec §2.5, §4A.4).

mod algo_fixture;

use algo_fixture::*;
use candle_core::{DType, Device, Tensor, Var};
use serde_json::Value;
use skild_core::algo::gae::{episode_ends, gae};
use skild_core::algo::grad_clip::clip_grad_norm;
use skild_core::algo::ppo::{
    masked_log_prob, ppo_loss, process_returns, PpoConfig, PpoMinibatch, RunningMeanStd,
};

fn cfg_from(inp: &Value) -> PpoConfig {
    PpoConfig {
        gamma: inp["gamma"].as_f64().unwrap(),
        gae_lambda: inp["gae_lambda"].as_f64().unwrap(),
        eps_clip: inp["eps_clip"].as_f64().unwrap(),
        vf_coef: inp["vf_coef"].as_f64().unwrap(),
        ent_coef: inp["ent_coef"].as_f64().unwrap(),
        max_grad_norm: inp["max_grad_norm"].as_f64().unwrap(),
        ..PpoConfig::default()
    }
}

fn table2(v: &Value) -> Vec<f32> {
    v.as_array().unwrap().iter().flat_map(f32s).collect()
}

fn ids_tensor(ids: &[usize], dev: &Device) -> Tensor {
    Tensor::from_vec(
        ids.iter().map(|i| *i as u32).collect::<Vec<_>>(),
        ids.len(),
        dev,
    )
    .unwrap()
}

#[test]
fn gae_process_and_learn_match_reference() {
    let fx = load("ppo_gae_loss.json");
    let inp = &fx["inputs"];
    let out = &fx["outputs"];
    let tols = &fx["tolerances"];
    let cfg = cfg_from(inp);
    assert_eq!(
        (cfg.eps_clip, cfg.ent_coef, cfg.max_grad_norm),
        (0.1, 0.1, 0.5),
        "spec defaults"
    );
    let b = &inp["buffer"];
    let rew = f64s(&b["rew"]);
    let terminated = bools(&b["terminated"]);
    let end = episode_ends(
        &terminated,
        &bools(&b["truncated"]),
        &usizes(&b["unfinished_index"]),
    );

    // Part 1: GAE with fixed V(s), V(s').
    let g = gae(
        &rew,
        &f64s(&inp["gae"]["v_s"]),
        &f64s(&inp["gae"]["v_s_next"]),
        &terminated,
        &end,
        cfg.gamma,
        cfg.gae_lambda,
    );
    let tol_gae = Tol::from_json(&tols["gae"]);
    assert_close(
        "gae.advantage",
        &g.advantage,
        &f64s(&out["gae"]["advantage"]),
        tol_gae,
    );
    assert_close(
        "gae.returns",
        &g.returns,
        &f64s(&out["gae"]["returns"]),
        tol_gae,
    );

    // Part 2: process step with the old lookup tables.
    let ppo = &inp["ppo"];
    let dev = Device::Cpu;
    let num_actions = inp["num_actions"].as_u64().unwrap() as usize;
    let obs = usizes(&b["obs_id"]);
    let obs_next = usizes(&b["obs_next_id"]);
    let act = usizes(&b["act"]);
    let rows_n = obs.len();
    let values_old = f32s(&ppo["values_old"]);
    let v_s: Vec<f64> = obs.iter().map(|&i| values_old[i] as f64).collect();
    let v_s_next: Vec<f64> = obs_next.iter().map(|&i| values_old[i] as f64).collect();
    let rms = &ppo["ret_rms_before"];
    let mut ret_rms = RunningMeanStd {
        mean: rms["mean"].as_f64().unwrap(),
        var: rms["var"].as_f64().unwrap(),
        count: rms["count"].as_f64().unwrap(),
    };
    let targets = process_returns(&rew, &v_s, &v_s_next, &terminated, &end, &mut ret_rms, &cfg);
    let pout = &out["ppo_process_fn"];
    let tol_p = Tol::from_json(&tols["ppo_process_fn"]);
    assert_close(
        "ppo_process_fn.v_s_old",
        &v_s,
        &f64s(&pout["v_s_old"]),
        tol_p,
    );
    assert_close(
        "ppo_process_fn.adv_unnormalised",
        &targets.advantage,
        &f64s(&pout["adv_unnormalised"]),
        tol_p,
    );
    assert_close(
        "ppo_process_fn.returns_normalised",
        &targets.returns,
        &f64s(&pout["returns_normalised"]),
        tol_p,
    );
    let after = &pout["ret_rms_after"];
    assert_close(
        "ppo_process_fn.ret_rms_after",
        &[ret_rms.mean, ret_rms.var, ret_rms.count],
        &[
            after["mean"].as_f64().unwrap(),
            after["var"].as_f64().unwrap(),
            after["count"].as_f64().unwrap(),
        ],
        Tol {
            abs: 1e-6,
            rel: 1e-9,
        },
    );

    let n_rows_table = ppo["logits_old"].as_array().unwrap().len();
    let mask_rows: Vec<u8> = ppo["action_mask"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| bools(r).into_iter().map(u8::from))
        .collect();
    let mask = Tensor::from_vec(mask_rows, (rows_n, num_actions), &dev).unwrap();
    let obs_t = ids_tensor(&obs, &dev);
    let act_t = ids_tensor(&act, &dev);
    let logits_old = Tensor::from_vec(
        table2(&ppo["logits_old"]),
        (n_rows_table, num_actions),
        &dev,
    )
    .unwrap();
    let logp_old =
        masked_log_prob(&logits_old.index_select(&obs_t, 0).unwrap(), &mask, &act_t).unwrap();
    let logp_old64: Vec<f64> = logp_old.iter().map(|x| *x as f64).collect();
    assert_close(
        "ppo_process_fn.logp_old",
        &logp_old64,
        &f64s(&pout["logp_old"]),
        tol_p,
    );

    // Part 3: one learn minibatch on the new tables, gradients after clip_grad_norm(0.5).
    let actor = Var::from_tensor(
        &Tensor::from_vec(
            table2(&ppo["logits_new"]),
            (n_rows_table, num_actions),
            &dev,
        )
        .unwrap(),
    )
    .unwrap();
    let critic =
        Var::from_tensor(&Tensor::from_vec(f32s(&ppo["values_new"]), n_rows_table, &dev).unwrap())
            .unwrap();
    let logits = actor.as_tensor().index_select(&obs_t, 0).unwrap();
    let values = critic.as_tensor().index_select(&obs_t, 0).unwrap();
    let to_t = |xs: &[f64]| {
        Tensor::from_vec(
            xs.iter().map(|x| *x as f32).collect::<Vec<_>>(),
            xs.len(),
            &dev,
        )
        .unwrap()
    };
    let mb = PpoMinibatch {
        act: act_t.clone(),
        mask: mask.clone(),
        logp_old,
        advantage: targets.advantage.clone(),
        returns: to_t(&targets.returns),
        v_old: to_t(&v_s),
    };
    let loss = ppo_loss(&logits, &values, &mb, &cfg).unwrap();
    let lout = &out["ppo_learn"];
    let tol_l = Tol::from_json(&tols["ppo_learn"]);
    let scalar = |t: &Tensor| t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap();
    assert_close(
        "ppo_learn.loss_clip",
        &[scalar(&loss.clip)],
        &[lout["loss_clip"].as_f64().unwrap()],
        tol_l,
    );
    assert_close(
        "ppo_learn.loss_vf",
        &[scalar(&loss.vf)],
        &[lout["loss_vf"].as_f64().unwrap()],
        tol_l,
    );
    assert_close(
        "ppo_learn.entropy_mean",
        &[scalar(&loss.entropy)],
        &[lout["entropy_mean"].as_f64().unwrap()],
        tol_l,
    );
    assert_close(
        "ppo_learn.loss_total",
        &[scalar(&loss.total)],
        &[lout["loss_total"].as_f64().unwrap()],
        tol_l,
    );
    let ent: Vec<f64> = loss
        .entropy_per_sample
        .to_vec1::<f32>()
        .unwrap()
        .into_iter()
        .map(f64::from)
        .collect();
    assert_close(
        "ppo_learn.entropy_new",
        &ent,
        &f64s(&lout["entropy_new"]),
        tol_l,
    );
    let logp: Vec<f64> = loss.logp.iter().map(|x| *x as f64).collect();
    assert_close("ppo_learn.logp_new", &logp, &f64s(&lout["logp_new"]), tol_l);
    assert_eq!(
        loss.kept, rows_n,
        "all surrogate terms are finite in the fixture"
    );

    let mut grads = loss.total.backward().unwrap();
    clip_grad_norm(
        &mut grads,
        &[actor.clone(), critic.clone()],
        cfg.max_grad_norm,
    )
    .unwrap();
    let ga = grads
        .get(actor.as_tensor())
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let gc = grads
        .get(critic.as_tensor())
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let want_a = rows(&lout["actor_logits_table_grad_obs_rows"], f64s);
    let got_a: Vec<Vec<f64>> = obs
        .iter()
        .map(|&i| ga[i].iter().map(|x| *x as f64).collect())
        .collect();
    assert_close_2d(
        "ppo_learn.actor_logits_table_grad_obs_rows",
        &got_a,
        &want_a,
        tol_l,
    );
    let got_c: Vec<f64> = obs.iter().map(|&i| gc[i] as f64).collect();
    assert_close(
        "ppo_learn.critic_value_table_grad_obs_rows",
        &got_c,
        &f64s(&lout["critic_value_table_grad_obs_rows"]),
        tol_l,
    );
    // Rows not in the minibatch get no gradient.
    assert!(ga
        .iter()
        .enumerate()
        .filter(|(i, _)| !obs.contains(i))
        .all(|(_, r)| r.iter().all(|x| *x == 0.0)));
}

#[test]
fn non_finite_surrogate_terms_are_dropped() {
    let dev = Device::Cpu;
    let logits =
        Var::from_tensor(&Tensor::new(&[[0.5f32, -0.5], [0.1, 0.2]], &dev).unwrap()).unwrap();
    let values = Tensor::new(&[0.0f32, 0.0], &dev).unwrap();
    let mb = PpoMinibatch {
        act: Tensor::new(&[0u32, 1], &dev).unwrap(),
        mask: Tensor::new(&[[1u8, 1], [1, 1]], &dev).unwrap(),
        // Row 0's id was invalid when logp_old was recorded: its ratio is +∞.
        logp_old: vec![f32::NEG_INFINITY, -0.7],
        advantage: vec![1.0, -1.0],
        returns: Tensor::new(&[0.0f32, 0.0], &dev).unwrap(),
        v_old: Tensor::new(&[0.0f32, 0.0], &dev).unwrap(),
    };
    let loss = ppo_loss(logits.as_tensor(), &values, &mb, &PpoConfig::default()).unwrap();
    assert_eq!(loss.kept, 1);
    let total = loss.total.to_scalar::<f32>().unwrap();
    assert!(total.is_finite());
    let grads = loss.total.backward().unwrap();
    let g = grads
        .get(logits.as_tensor())
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    assert!(g.iter().flatten().all(|x| x.is_finite()));
}
