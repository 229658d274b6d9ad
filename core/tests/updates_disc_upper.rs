//! Discriminator (spec §4A.3) and masked PPO (§4A.4) learners.

mod updates_support;

use candle_core::{DType, Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skild_core::algo::goal::SkillGoal;
use skild_core::updates::{DiscriminatorLearner, UpperBatch, UpperLearner};
use updates_support::{cleaning_car, replay, tiny_config, DataShape};

fn temp_file(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("skild-updates-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("{name}.safetensors"))
}

#[test]
fn discriminator_learns_z_from_the_next_factor_value() {
    let mut cfg = tiny_config();
    cfg.diayn.lr = 1e-3;
    let spec = cleaning_car();
    let shape = DataShape {
        z_in_next_obs: true,
        ..DataShape::default()
    };
    let r = replay(&cfg, 400, shape, 9);
    let mut d = DiscriminatorLearner::new(spec, &cfg, 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let acc: Vec<f64> = (0..300)
        .map(|_| {
            d.update(&r, &mut rng)
                .unwrap()
                .expect("reached rows")
                .accuracy
        })
        .collect();
    let early = acc[..10].iter().sum::<f64>() / 10.0;
    let late = acc[290..].iter().sum::<f64>() / 10.0;
    assert!(
        late > 0.9 && late > early + 0.3,
        "accuracy {early} → {late}"
    );
    assert_eq!(d.updates(), 300);

    // log q + log K is above chance for the true z and below it for a wrong one.
    let next: Vec<u8> = {
        let mut v = vec![0u8; spec.num_vars()];
        v[spec.var_range(3).start] = 2;
        v
    };
    let goal = |z| SkillGoal {
        row: skild_envs::GraphRow {
            factor: 3,
            parents: 1 << 3,
        },
        z,
    };
    let q = d
        .log_q_plus_log_k(&[goal(2), goal(0)], &[&next, &next])
        .unwrap();
    assert!(q[0] > 0.0 && q[1] < 0.0, "{q:?}");

    // Save → load → next update identical; a missing tensor is named.
    let path = temp_file("disc");
    d.save(&path).unwrap();
    let mut rng2 = rng.clone();
    let a = d.update(&r, &mut rng).unwrap().unwrap();
    let mut e = DiscriminatorLearner::new(spec, &cfg, 77).unwrap();
    e.load(&path).unwrap();
    let b = e.update(&r, &mut rng2).unwrap().unwrap();
    assert_eq!(a.loss.to_bits(), b.loss.to_bits());
    let mut t = candle_core::safetensors::load(&path, &Device::Cpu).unwrap();
    t.remove("power.fc1.u");
    candle_core::safetensors::save(&t, &path).unwrap();
    let err = e.load(&path).unwrap_err().to_string();
    assert!(
        err.contains("power.fc1.u") && err.contains("missing"),
        "{err}"
    );
}

#[test]
fn discriminator_skips_without_reached_rows() {
    let cfg = tiny_config();
    let shape = DataShape {
        never_reached: true,
        ..DataShape::default()
    };
    let r = replay(&cfg, 100, shape, 3);
    let mut d = DiscriminatorLearner::new(cleaning_car(), &cfg, 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    assert_eq!(d.update(&r, &mut rng).unwrap(), None);
    assert_eq!(d.updates(), 0);
}

/// One-step episodes over 4 observations; ids 0..4 valid, id 2 pays 1, the others 0.
fn bandit_batch(rng: &mut ChaCha8Rng, n: usize, obs_dim: usize) -> UpperBatch {
    let mut b = UpperBatch::default();
    for _ in 0..n {
        let mut o = vec![0f32; obs_dim];
        o[rng.random_range(0..4)] = 1.0;
        b.obs.extend_from_slice(&o);
        b.obs_next.extend_from_slice(&o);
        let a = rng.random_range(0..4u32);
        b.actions.push(a);
        b.rewards.push(if a == 2 { 1.0 } else { 0.0 });
        b.terminated.push(true);
        b.truncated.push(false);
        b.stream_end.push(false);
    }
    b
}

#[test]
fn ppo_raises_the_rewarded_action_and_masks_invalid_ids() {
    let mut cfg = tiny_config();
    cfg.upper.lr = 1e-3;
    cfg.upper.repeat_per_collect = 4;
    let obs_dim = 6;
    let mut u = UpperLearner::new(obs_dim, cfg.upper.action_space_n, &cfg, false, 4).unwrap();
    let mask: Vec<bool> = (0..8).map(|a| a < 4).collect();
    let probe = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let p0 = u.probs(&probe, &mask).unwrap();
    assert!(p0[4..].iter().all(|p| *p == 0.0), "masked ids: {p0:?}");
    assert!((p0.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..5 {
        let b = bandit_batch(&mut rng, 64, obs_dim);
        let s = u.update(&b, &mask, &mut rng).unwrap();
        assert_eq!(s.records, 64);
        assert!(s.minibatches > 0 && s.loss.is_finite());
    }
    let p1 = u.probs(&probe, &mask).unwrap();
    assert!(p1[2] > p0[2] + 0.1, "π(2) {} → {}", p0[2], p1[2]);
    assert!(p1[4..].iter().all(|p| *p == 0.0));
    assert_eq!(u.updates(), 5);
}

#[test]
fn ppo_is_seeded_resumable_and_names_bad_tensors() {
    let cfg = tiny_config();
    let obs_dim = 6;
    let mask = vec![true; 8];
    let mut data_rng = ChaCha8Rng::seed_from_u64(2);
    let b1 = bandit_batch(&mut data_rng, 40, obs_dim);
    let b2 = bandit_batch(&mut data_rng, 40, obs_dim);
    let run = |seed| {
        let mut u = UpperLearner::new(obs_dim, cfg.upper.action_space_n, &cfg, true, seed).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s1 = u.update(&b1, &mask, &mut rng).unwrap();
        (u, rng, s1.loss.to_bits())
    };
    let (mut a, mut rng_a, la) = run(3);
    let (_, _, lb) = run(3);
    assert_eq!(la, lb, "same seed, same loss");
    let path = temp_file("upper");
    a.save(&path).unwrap();
    let mut rng_b = rng_a.clone();
    let next_a = a.update(&b2, &mask, &mut rng_a).unwrap();
    let mut c = UpperLearner::new(obs_dim, cfg.upper.action_space_n, &cfg, true, 55).unwrap();
    c.load(&path).unwrap();
    assert_eq!(c.return_stats(), {
        let mut a2 = UpperLearner::new(obs_dim, cfg.upper.action_space_n, &cfg, true, 3).unwrap();
        a2.load(&path).unwrap();
        a2.return_stats()
    });
    let next_c = c.update(&b2, &mask, &mut rng_b).unwrap();
    assert_eq!(next_a.loss.to_bits(), next_c.loss.to_bits());

    let mut t = candle_core::safetensors::load(&path, &Device::Cpu).unwrap();
    t.insert(
        "weights.critic.1.bias".into(),
        Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&t, &path).unwrap();
    let err = c.load(&path).unwrap_err().to_string();
    assert!(
        err.contains("weights.critic.1.bias") && err.contains("[3]"),
        "{err}"
    );
    t.remove("adam.m.actor.0.weight");
    t.remove("weights.critic.1.bias");
    candle_core::safetensors::save(&t, &path).unwrap();
    let err = c.load(&path).unwrap_err().to_string();
    assert!(err.contains("weights.critic.1.bias"), "{err}");

    // Bad input is named.
    let mut bad = b2.clone();
    bad.actions[3] = 8;
    let err = c.update(&bad, &mask, &mut rng_b).unwrap_err().to_string();
    assert!(err.contains("actions") && err.contains("[3]"), "{err}");
}
