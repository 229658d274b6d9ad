//! Properties of the Minecraft env under random action sequences (envs.md §5): state JSON
//! round-trips, no panics, entities stay on the grid, counts stay observable, graphs keep their
//! diagonal, truncation exactly at the horizon.

use proptest::prelude::*;
use skild_envs::minecraft2d::{Minecraft2d, SPEC};
use skild_envs::FactoredEnv;

const V: usize = 33;

fn observe(env: &Minecraft2d) -> [u8; V] {
    let mut o = [0; V];
    env.observe(&mut o);
    o
}

/// Actions biased towards USE/crafting so that inventories actually fill up.
fn actions(max_len: usize) -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(
        prop_oneof![3 => 0usize..4, 2 => Just(4usize), 1 => 5usize..9],
        0..max_len,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn state_round_trips_after_any_prefix(prefix in actions(400), suffix in actions(60)) {
        let mut env = Minecraft2d::new(0);
        for &a in &prefix {
            env.step(a).unwrap();
        }
        let mut copy = Minecraft2d::new(0);
        copy.set_state(&env.get_state()).unwrap();
        prop_assert_eq!(copy.get_state(), env.get_state());
        prop_assert_eq!(observe(&copy), observe(&env));
        for &a in &suffix {
            let (x, y) = (env.step(a).unwrap(), copy.step(a).unwrap());
            prop_assert_eq!(x, y);
            prop_assert_eq!(observe(&copy), observe(&env));
            prop_assert_eq!(copy.variable_graph(), env.variable_graph());
        }
    }

    #[test]
    fn random_episodes_keep_the_invariants(seq in actions(520)) {
        let mut env = Minecraft2d::new(0);
        for (t, &a) in seq.iter().enumerate() {
            let info = env.step(a).unwrap();
            prop_assert_eq!(info.truncated, t + 1 >= SPEC.horizon as usize);
            prop_assert!(!info.terminated);
            let o = observe(&env);
            prop_assert!(o[0] >= 1 && o[0] <= 8 && o[1] >= 1 && o[1] <= 8, "agent inside: {:?}", &o[..2]);
            prop_assert!(o[2] < 4);
            for e in 0..11 {
                let (x, y) = (o[3 + 2 * e], o[4 + 2 * e]);
                prop_assert!((x, y) == (0, 0) || (1..=8).contains(&x) && (1..=8).contains(&y), "entity {} at {:?}", e, (x, y));
                prop_assert!((x, y) != (o[0], o[1]), "agent on entity {}", e);
            }
            prop_assert!(o[25..].iter().all(|&c| c <= 3), "inventory {:?}", &o[25..]);
            for i in 0..SPEC.num_factors() {
                prop_assert!(info.graph.get(i, i), "diagonal of factor {}", i);
            }
            let vg = env.variable_graph().unwrap();
            prop_assert_eq!(vg.len(), V);
            for (r, row) in vg.iter().enumerate() {
                prop_assert!(row >> r & 1 == 1 && row >> (V + 1) == 0);
            }
            let task = info.tasks[0];
            prop_assert_eq!(task.success, o[25] > 0);
            prop_assert_eq!(task.reward, if task.success { 1.0 } else { 0.0 });
            prop_assert!([0u8, 1, 4, 5].contains(&task.stage_completion));
        }
        // Every step's observation fits the one-hot encoding.
        let mut flat = vec![0f32; SPEC.flat_dim()];
        SPEC.one_hot_into(&observe(&env), &mut flat);
        prop_assert_eq!(flat.iter().sum::<f32>() as usize, SPEC.num_vars());
    }

    #[test]
    fn invalid_actions_are_errors(a in 9usize..1000) {
        let mut env = Minecraft2d::new(0);
        prop_assert!(env.step(a).is_err());
        prop_assert_eq!(env.step_count(), 0);
    }
}

#[test]
fn episode_truncates_exactly_at_500() {
    let mut env = Minecraft2d::new(0);
    for t in 1..=SPEC.horizon {
        let info = env.step((t % 9) as usize).unwrap();
        assert_eq!(info.truncated, t == SPEC.horizon, "step {t}");
    }
    env.reset(1);
    assert_eq!(env.step_count(), 0);
    assert!(!env.step(0).unwrap().truncated);
}
