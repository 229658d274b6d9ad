//! VecEnv against single envs: buffers, auto-reset at the horizon, determinism, errors.

use skild_envs::minecraft2d::Minecraft2d;
use skild_envs::mini_behavior::{CleaningCar, InstallingPrinter, Thawing};
use skild_envs::vec_env::{episode_seed, one_hot_batch, AnyVecEnv, VecEnv};
use skild_envs::{EnvError, FactoredEnv, ENV_IDS, MAX_TASKS};

/// Tiny deterministic action stream (xorshift64*).
struct Actions(u64);

impl Actions {
    fn next(&mut self, n: u32) -> u32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 33) % n as u64) as u32
    }

    fn batch(&mut self, b: usize, n: u32) -> Vec<u32> {
        (0..b).map(|_| self.next(n)).collect()
    }
}

fn observe_dyn(env: &dyn FactoredEnv) -> Vec<u8> {
    let mut o = vec![0; env.spec().num_vars()];
    env.observe(&mut o);
    o
}

fn observe(env: &impl FactoredEnv) -> Vec<u8> {
    let mut o = vec![0; env.spec().num_vars()];
    env.observe(&mut o);
    o
}

/// Step a VecEnv of `E` and B single envs side by side through one auto-reset.
fn check_against_single_envs<E: FactoredEnv + Clone>(make: fn(u64) -> E) {
    const B: usize = 3;
    let mut venv = VecEnv::new(make(0), B, 42);
    let mut singles: Vec<E> = (0..B).map(|k| make(episode_seed(42, k, 0))).collect();
    let v = venv.spec().num_vars();
    let horizon = venv.spec().horizon as usize;
    let num_actions = venv.spec().num_actions() as u32;
    let mut acts = Actions(7);
    let mut returns = [0f32; B];
    let tasks = venv.spec().tasks.len();
    let mut any_success = [[false; MAX_TASKS]; B];
    for t in 1..=horizon + 3 {
        let before = venv.obs().to_vec();
        let actions = acts.batch(B, num_actions);
        venv.step(&actions).unwrap();
        assert_eq!(venv.prev_obs(), &before[..]);
        for k in 0..B {
            let info = singles[k].step(actions[k] as usize).unwrap();
            let terminal = observe(&singles[k]);
            assert_eq!(
                &venv.next_obs()[k * v..(k + 1) * v],
                &terminal[..],
                "t {t} env {k}"
            );
            assert_eq!(venv.rewards()[k], info.tasks[0].reward);
            assert_eq!(venv.success()[k], info.tasks[0].success);
            assert_eq!(venv.graphs()[k], info.graph);
            assert_eq!(venv.truncated()[k], t == horizon);
            assert_eq!(venv.done(k), t == horizon);
            returns[k] += info.tasks[0].reward;
            for (j, task) in info.tasks[..tasks].iter().enumerate() {
                any_success[k][j] |= task.success;
            }
            if t == horizon {
                singles[k].reset(episode_seed(42, k, 1));
                assert_eq!(
                    &venv.obs()[k * v..(k + 1) * v],
                    &observe(&singles[k])[..],
                    "reset obs"
                );
                assert_ne!(
                    venv.obs(),
                    venv.next_obs(),
                    "terminal and reset observations both kept"
                );
            } else {
                assert_eq!(&venv.obs()[k * v..(k + 1) * v], &terminal[..]);
            }
        }
        if t == horizon {
            let done = venv.finished_episodes();
            assert_eq!(done.len(), B);
            for (k, ep) in done.iter().enumerate() {
                assert_eq!((ep.env, ep.length), (k, horizon as u32));
                assert_eq!(ep.returns[0], returns[k]);
                assert_eq!(ep.success, any_success[k], "env {k}: success per task");
            }
        } else {
            assert!(venv.finished_episodes().is_empty());
        }
    }
    assert_eq!(venv.envs()[0].step_count(), 3, "new episode running");
}

#[test]
fn buffers_match_single_envs_and_reset_at_the_horizon() {
    check_against_single_envs(Minecraft2d::new);
    check_against_single_envs(InstallingPrinter::new);
    check_against_single_envs(Thawing::new);
    check_against_single_envs(CleaningCar::new);
}

#[test]
fn same_seed_same_buffers() {
    let run = |id, seed| {
        let mut venv = AnyVecEnv::new(id, 4, seed).unwrap();
        let n = venv.spec().num_actions() as u32;
        let mut acts = Actions(3);
        let mut trail = Vec::new();
        for _ in 0..600 {
            venv.step(&acts.batch(4, n)).unwrap();
            trail.extend_from_slice(venv.obs());
            trail.extend(venv.rewards().iter().map(|r| *r as u8));
            trail.extend(
                venv.graphs()
                    .iter()
                    .flat_map(|g| g.rows().to_vec())
                    .map(|r| r as u8),
            );
        }
        trail
    };
    for id in ENV_IDS {
        assert_eq!(run(id, 5), run(id, 5), "{id}");
    }
}

#[test]
fn invalid_action_steps_no_env() {
    let mut venv = VecEnv::new(Minecraft2d::new(0), 2, 0);
    let before = venv.obs().to_vec();
    let err = venv.step(&[0, 9]).unwrap_err();
    assert!(matches!(err, EnvError::InvalidAction { action: 9, .. }));
    assert_eq!(venv.obs(), &before[..]);
    assert_eq!(venv.envs()[0].step_count(), 0);
}

#[test]
fn one_hot_batch_matches_per_row_encoding() {
    let mut venv = VecEnv::new(Minecraft2d::new(0), 2, 0);
    venv.step(&[0, 3]).unwrap();
    let spec = venv.spec();
    let (v, d) = (spec.num_vars(), spec.flat_dim());
    let mut flat = vec![0f32; 2 * d];
    one_hot_batch(spec, venv.obs(), &mut flat);
    for k in 0..2 {
        let mut row = vec![0f32; d];
        spec.one_hot_into(&venv.obs()[k * v..(k + 1) * v], &mut row);
        assert_eq!(&flat[k * d..(k + 1) * d], &row[..]);
        assert_eq!(row.iter().sum::<f32>(), v as f32);
    }
}

#[test]
fn any_vec_env_by_id() {
    let err = AnyVecEnv::new("nethack", 1, 0).unwrap_err();
    assert!(matches!(err, EnvError::UnknownEnv { .. }));
    for id in ENV_IDS {
        let mut venv = AnyVecEnv::new(id, 2, 0).unwrap();
        assert_eq!(venv.spec().id, id);
        let single = skild_envs::make_env(id, episode_seed(0, 1, 0)).unwrap();
        let v = venv.spec().num_vars();
        assert_eq!(
            &venv.obs()[v..],
            &observe_dyn(single.as_ref())[..],
            "{id}: env 1 reset like a single env"
        );
        let horizon = venv.spec().horizon;
        for t in 1..=horizon {
            venv.step(&[0, 1]).unwrap();
            assert_eq!(venv.truncated(), &[t == horizon; 2], "{id} step {t}");
        }
        assert_eq!(venv.finished_episodes().len(), 2);
        assert_eq!(venv.graphs().len(), 2);
        assert_eq!(venv.render(1).width, venv.render(0).width);
    }
}

/// Restarting at the episode counters of a run that stopped at an episode boundary continues the
/// very same episodes (what `train --resume` relies on).
#[test]
fn restart_at_an_episode_boundary_continues_the_same_episodes() {
    let mut a = AnyVecEnv::new("installing_printer", 3, 11).unwrap();
    let horizon = a.spec().horizon as usize;
    let actions = |t: usize| -> Vec<u32> { (0..3).map(|k| ((t * 7 + k * 3) % 4) as u32).collect() };
    for t in 0..horizon {
        a.step(&actions(t)).unwrap();
    }
    assert!(
        (0..3).all(|k| a.done(k)),
        "all envs end together at the horizon"
    );
    let episodes = a.episodes_started().to_vec();
    assert_eq!(episodes, vec![2, 2, 2]);
    let mut b = AnyVecEnv::new("installing_printer", 3, 11).unwrap();
    b.restart_at(11, &episodes);
    assert_eq!(a.obs(), b.obs());
    for t in 0..20 {
        a.step(&actions(t)).unwrap();
        b.step(&actions(t)).unwrap();
        assert_eq!(a.next_obs(), b.next_obs(), "step {t}");
        assert_eq!(a.graphs(), b.graphs(), "step {t}");
    }
}

/// A skipped env is not stepped (its observation, episode clock and reset seed stay), while the
/// others step exactly as without a mask (gymnasium's next-step autoreset in the Python package).
#[test]
fn step_masked_leaves_skipped_envs_where_they_are() {
    let mut masked = AnyVecEnv::new("thawing", 3, 5).unwrap();
    let mut plain = AnyVecEnv::new("thawing", 3, 5).unwrap();
    let (v, t) = (masked.spec().num_vars(), masked.spec().tasks.len());
    let mut acts = Actions(3);
    for step in 0..40 {
        let actions = acts.batch(3, masked.spec().num_actions() as u32);
        let before = masked.obs().to_vec();
        masked.step_masked(&actions, &[false, true, false]).unwrap();
        plain.step(&actions).unwrap();
        for k in [0, 2] {
            let row = k * v..(k + 1) * v;
            assert_eq!(
                masked.next_obs()[row.clone()],
                plain.next_obs()[row],
                "step {step}"
            );
            assert_eq!(masked.graphs()[k], plain.graphs()[k], "step {step}");
        }
        assert_eq!(masked.obs()[v..2 * v], before[v..2 * v], "step {step}");
        assert_eq!(masked.next_obs()[v..2 * v], before[v..2 * v]);
        assert_eq!(masked.rewards()[t..2 * t], vec![0.0; t][..]);
        assert!(!masked.done(1));
        assert_eq!(masked.graphs()[1], skild_envs::Graph::identity(6));
    }
    let bad = masked.step_masked(&[0, 99, 0], &[false, true, false]);
    assert!(
        matches!(bad, Err(EnvError::InvalidAction { action: 99, .. })),
        "{bad:?}"
    );
}

/// Restoring one env's state puts it in every observation buffer, and it then steps as a single
/// env restored to the same state.
#[test]
fn set_state_restores_one_env_of_the_batch() {
    let mut donor = skild_envs::make_env("cleaning_car", 9).unwrap();
    for a in [2, 2, 1, 2, 3] {
        donor.step(a).unwrap();
    }
    let state = donor.get_state();
    let mut venv = AnyVecEnv::new("cleaning_car", 2, 1).unwrap();
    venv.set_state(1, &state).unwrap();
    let v = venv.spec().num_vars();
    let expected = observe_dyn(donor.as_ref());
    assert_eq!(venv.obs()[v..], expected[..]);
    assert_eq!(venv.prev_obs()[v..], expected[..]);
    for a in [0u32, 2, 2, 4, 5, 6] {
        venv.step(&[0, a]).unwrap();
        let info = donor.step(a as usize).unwrap();
        assert_eq!(venv.next_obs()[v..], observe_dyn(donor.as_ref())[..]);
        assert_eq!(venv.graphs()[1], info.graph);
    }
    let broken = serde_json::json!({"width": "ten"});
    assert!(matches!(
        venv.set_state(0, &broken),
        Err(EnvError::InvalidState { .. })
    ));
}
