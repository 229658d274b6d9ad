//! Networks of the SkiLD learners as candle modules: a struct with `new(vb, cfg)` and `forward`,
//! parameters under `VarBuilder` prefixes (spec §2.3–§2.5).
//!
//! - [`torch_linear`]: linear layers / MLPs with PyTorch's default init.
//! - [`noisy_linear`]: factorised NoisyLinear, stacked over factor nets.
//! - [`skill_network`]: the wide Rainbow skill network (N dueling C51 heads, §2.4).
//! - [`discriminator`]: the spectral-norm DIAYN discriminator (§2.3).
//! - [`actor_critic`]: the PPO actor-critic of π_G / π_task (§2.5).
//! - [`skill_input`]: the input vector of every lower net (obs ++ goal ++ counter, §2.4).
//! - [`adam`]: the Adam optimiser every learner uses (fused step, checkpointable state).
//!
//! Seeded construction: build under [`SeededInit::var_builder`] (candle's own init sampling is
//! not seedable), so one seed gives bit-identical weights.

pub mod actor_critic;
pub mod adam;
pub mod discriminator;
pub mod noisy_linear;
pub mod skill_input;
pub mod skill_network;
pub mod torch_linear;

pub use crate::dynamics::init::{sorted_vars, SeededInit};

#[cfg(test)]
mod tests {
    use super::actor_critic::{ActorCritic, ActorCriticConfig};
    use super::discriminator::{Discriminator, DiscriminatorConfig};
    use super::skill_network::{SkillNetwork, SkillNetworkConfig};
    use candle_core::{DType, Device, Tensor, D};
    use candle_nn::{VarBuilder, VarMap};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn vb(map: &VarMap) -> VarBuilder<'_> {
        VarBuilder::from_varmap(map, DType::F32, &Device::Cpu)
    }

    /// 3 factor nets, input 7, 4 actions × 5 atoms, hidden 16, noise drawn from `seed`.
    fn tiny_skill_network(seed: u64) -> (VarMap, SkillNetwork) {
        let map = VarMap::new();
        let cfg = SkillNetworkConfig {
            factors: 3,
            input_dim: 7,
            num_actions: 4,
            num_atoms: 5,
            hidden: 16,
            sigma0: 0.5,
        };
        let net = SkillNetwork::new(vb(&map), &cfg).unwrap();
        net.resample_noise(&mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        (map, net)
    }

    #[test]
    fn skill_network_shapes_and_distributions() {
        let (map, net) = tiny_skill_network(1);
        let x = Tensor::randn(0f32, 1.0, (2, 7), &Device::Cpu).unwrap();
        let p = net.forward_shared(&x, true).unwrap();
        assert_eq!(p.dims(), &[2, 3, 4, 5]);
        let sums = p
            .sum(D::Minus1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-5));
        // Noise changes the output; the mean (eval) path is deterministic.
        let eval1 = net.forward_shared(&x, false).unwrap();
        let eval2 = net.forward_shared(&x, false).unwrap();
        let diff_eval = (&eval1 - &eval2)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let diff_noise = (&p - &eval1)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(diff_eval, 0.0);
        assert!(diff_noise > 0.0);
        // Per-factor inputs: factor f's output depends only on its own rows.
        let xs = Tensor::randn(0f32, 1.0, (3, 2, 7), &Device::Cpu).unwrap();
        let out = net.forward_per_factor(&xs, false).unwrap();
        assert_eq!(out.dims(), &[3, 2, 4, 5]);
        let xs2 = xs
            .slice_assign(
                &[0..1, 0..2, 0..7],
                &Tensor::zeros((1, 2, 7), DType::F32, &Device::Cpu).unwrap(),
            )
            .unwrap();
        let out2 = net.forward_per_factor(&xs2, false).unwrap();
        let d1 = (out.narrow(0, 1, 2).unwrap() - out2.narrow(0, 1, 2).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap();
        assert_eq!(
            d1.to_scalar::<f32>().unwrap(),
            0.0,
            "other factors unaffected"
        );
        assert!(map.all_vars().len() >= 14);
    }

    /// The one-action heads are the all-action head gathered: the same bits forward and the
    /// same bits in every weight gradient of a loss on the gathered atoms.
    #[test]
    fn one_action_heads_give_the_all_action_bits_and_gradients() {
        use super::skill_network::Head;
        use crate::algo::c51::taken_action_dist;
        let (map, net) = tiny_skill_network(2);
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (3, 2, 7), &dev).unwrap();
        let act = Tensor::new(&[0u32, 3, 1, 1, 2, 0], &dev).unwrap();
        let weights = Tensor::randn(0f32, 1.0, (6, 5), &dev).unwrap();
        let bits = |t: &Tensor| -> Vec<u32> {
            let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
            v.iter().map(|x| x.to_bits()).collect()
        };

        let all = net.forward_per_factor(&x, true).unwrap();
        let gathered = taken_action_dist(&all.reshape((6, 4, 5)).unwrap(), &act).unwrap();
        let one = net
            .forward_heads(&[(&x, Head::Action(&act))], true)
            .unwrap()
            .remove(0);
        assert_eq!(one.dims(), &[6, 5]);
        assert_eq!(bits(&one), bits(&gathered));
        let logits = net
            .forward_heads(&[(&x, Head::Logits)], true)
            .unwrap()
            .remove(0);
        assert_eq!(
            bits(&SkillNetwork::action_probs(&logits, &act).unwrap()),
            bits(&gathered)
        );

        let loss = |p: &Tensor| (p.log().unwrap() * &weights).unwrap().sum_all().unwrap();
        let g_all = loss(&gathered).backward().unwrap();
        let g_one = loss(&one).backward().unwrap();
        let vars = map.all_vars();
        assert!(vars.len() >= 14);
        for v in &vars {
            let (a, b) = (g_all.get(v.as_tensor()), g_one.get(v.as_tensor()));
            assert_eq!(a.is_some(), b.is_some(), "the same weights get a gradient");
            if let (Some(a), Some(b)) = (a, b) {
                assert_eq!(bits(a), bits(b), "gradient of a {:?} weight", v.dims());
            }
        }
    }

    #[test]
    fn discriminator_and_actor_critic_shapes() {
        let map = VarMap::new();
        let cfg = DiscriminatorConfig {
            graph_size: 11,
            factor_width: 5,
            hidden: 32,
            num_classes: 4,
        };
        let d = Discriminator::new(vb(&map).pp("disc"), &cfg).unwrap();
        let x = Tensor::randn(0f32, 1.0, (6, 16), &Device::Cpu).unwrap();
        let lp = d.log_probs(&x, true).unwrap();
        assert_eq!(lp.dims(), &[6, 4]);
        let s = lp.exp().unwrap().sum(1).unwrap().to_vec1::<f32>().unwrap();
        assert!(s.iter().all(|v| (v - 1.0).abs() < 1e-5));
        let grads = lp.sum_all().unwrap().backward().unwrap();
        assert!(
            map.all_vars()
                .iter()
                .filter(|v| grads.get(v.as_tensor()).is_some())
                .count()
                >= 6
        );

        let map = VarMap::new();
        let ac = ActorCritic::new(
            vb(&map),
            &ActorCriticConfig {
                obs_dim: 9,
                num_actions: 256,
                hidden: 32,
                critic_bottleneck: 256,
            },
        )
        .unwrap();
        let (logits, v) = ac
            .forward(&Tensor::randn(0f32, 1.0, (5, 9), &Device::Cpu).unwrap())
            .unwrap();
        assert_eq!(logits.dims(), &[5, 256]);
        assert_eq!(v.dims(), &[5]);
        assert_eq!(map.all_vars().len(), 14, "actor 3 + critic 4 linear layers");
    }

    #[test]
    fn spectral_norm_bounds_the_layer_gain() {
        let map = VarMap::new();
        let layer = super::discriminator::SpectralNormLinear::new(8, 8, vb(&map)).unwrap();
        // After enough power iterations ‖W/σ‖₂ ≈ 1: no input is amplified beyond ~1 (+ bias).
        let x = Tensor::randn(0f32, 1.0, (64, 8), &Device::Cpu).unwrap();
        for _ in 0..300 {
            layer.forward(&x, true).unwrap();
        }
        let zero = Tensor::zeros((1, 8), DType::F32, &Device::Cpu).unwrap();
        let b = layer.forward(&zero, false).unwrap();
        let y = layer.forward(&x, false).unwrap().broadcast_sub(&b).unwrap();
        let gain_sq = y.sqr().unwrap().sum(1).unwrap().to_vec1::<f32>().unwrap();
        let in_sq = x.sqr().unwrap().sum(1).unwrap().to_vec1::<f32>().unwrap();
        let max_gain = gain_sq
            .iter()
            .zip(&in_sq)
            .map(|(g, i)| (g / i).sqrt())
            .fold(0.0f32, f32::max);
        assert!(max_gain <= 1.02 && max_gain > 0.3, "gain {max_gain}");
    }
}
