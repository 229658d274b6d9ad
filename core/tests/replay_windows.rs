//! Policy batches of the lower replay: n-step windows inside a stream's skill segments and
//! HER relabelling identical to `algo::her` run on the full store (spec §3.3, §3.4, §4A.2).

mod replay_support;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use replay_support::*;
use skild_core::algo::goal::SkillGoal;
use skild_core::algo::her::{relabel, HerSlots};
use skild_core::replay::ring::{RingFill, Rings};
use skild_core::replay::LowerReplay;
use skild_core::transition::TransitionFlags;
use skild_envs::{Graph, GraphRow};
use std::collections::HashMap;

#[test]
fn nstep_windows_stop_at_skill_ends_terminations_and_the_unfinished_end() {
    let mut st = store(64, 2);
    // Segments by step: [0..3] skill end, [4..7] skill end, [8, 9] env terminated, [10..12] unfinished.
    let steps = stream(0, 0, 13, 4, 10, 3);
    let ends: Vec<u32> = steps
        .iter()
        .filter(|s| s.flags.skill_done)
        .map(|s| s.t)
        .collect();
    assert_eq!(ends, vec![3, 7, 9]);
    st.ingest(&batch_of(1, &steps)).unwrap();
    let step_of = |s: usize| st.episode_step(s).1;
    let ring = st.ring_slots(0);
    for (t, want) in [(5usize, 4..8u32), (8, 8..10), (0, 0..4), (11, 10..13)] {
        let seg: Vec<u32> = st.segment(ring[t]).into_iter().map(step_of).collect();
        assert_eq!(seg, want.collect::<Vec<_>>(), "segment of step {t}");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let b = st.sample_policy(0, 400, &mut rng).unwrap();
    let seg_end = |t: u32| [3u32, 7, 9, 12].into_iter().find(|&e| e >= t).unwrap();
    let rewards: Vec<f32> = b
        .steps
        .iter()
        .map(|s| st.episode_step(s.slot).1 as f32 + 1.0)
        .collect();
    let ret = b.nstep_returns(&rewards).unwrap();
    let mut seen = [false; 13];
    for (k, (w, r)) in b.windows.iter().zip(&ret).enumerate() {
        let t = st.episode_step(b.sampled.slots[k]).1;
        seen[t as usize] = true;
        let chain: Vec<u32> = w
            .chain
            .iter()
            .map(|&s| st.episode_step(b.steps[s].slot).1)
            .collect();
        let end = seg_end(t);
        let want: Vec<u32> = (0..3).map(|j| (t + j).min(end)).collect();
        assert_eq!(chain, want, "chain of step {t}");
        let m = ((end - t + 1) as usize).min(3);
        assert_eq!(r.rewards_used, m);
        let terminated = *want.last().unwrap() == 9;
        assert_eq!(r.bootstrap_mask, !terminated, "step {t}");
        let sum: f64 = (0..m)
            .map(|j| 0.9f64.powi(j as i32) * (t + j as u32 + 1) as f64)
            .sum();
        assert!(
            (r.reward_sum - sum).abs() < 1e-9,
            "step {t}: {} vs {sum}",
            r.reward_sum
        );
        let disc = if terminated {
            0.0
        } else {
            0.9f64.powi(m as i32)
        };
        assert!((r.bootstrap_discount - disc).abs() < 1e-12);
        assert_eq!(b.steps[b.sample_steps[k]].slot, b.sampled.slots[k]);
    }
    assert!(seen.iter().all(|&s| s), "every step sampled at least once");
    // Every window step carries the policy's factor (relabelled when the skill was another's).
    assert!(b.steps.iter().all(|s| s.desired.row.factor == 0));
    assert!(b.steps.iter().any(|s| s.relabelled) && b.steps.iter().any(|s| s.skill_factor != 0));
    assert!(b.nstep_returns(&rewards[1..]).is_err());
}

/// The full-store arrays `algo::her` takes, rebuilt through the public accessors.
struct FullStore {
    sub: usize,
    fills: Vec<RingFill>,
    done: Vec<bool>,
    graphs: Vec<Graph>,
    option_choice: Vec<usize>,
    desired: Vec<SkillGoal>,
    valid: Vec<Vec<u64>>,
}

fn full_store(st: &LowerReplay) -> FullStore {
    let (sub, slots) = (st.sub_size(), st.num_slots());
    let rings = slots / sub;
    let mut f = FullStore {
        sub,
        fills: Vec::new(),
        done: vec![false; slots],
        graphs: vec![Graph::empty(6); slots],
        option_choice: vec![0; slots],
        desired: vec![
            SkillGoal {
                row: GraphRow {
                    factor: 0,
                    parents: 0
                },
                z: 0
            };
            slots
        ],
        valid: (0..6)
            .map(|i| (0..128u32).map(|c| st.valid_count(i, c)).collect())
            .collect(),
    };
    for r in 0..rings {
        let ring = st.ring_slots(r);
        let ptr = ring.last().map_or(0, |&s| (s % sub + 1) % sub);
        f.fills.push(RingFill {
            len: ring.len(),
            insertion_pointer: ptr,
        });
        for &s in &ring {
            let fl: TransitionFlags = st.flags(s);
            f.done[s] = fl.terminated || fl.truncated || fl.skill_done;
            f.graphs[s] = st.graph(s);
            let sk = st.skill(s);
            f.option_choice[s] = sk.factor as usize;
            f.desired[s] = SkillGoal {
                row: GraphRow {
                    factor: sk.factor,
                    parents: sk.parents,
                },
                z: sk.z as usize,
            };
        }
    }
    f
}

#[test]
fn her_on_ingested_data_matches_algo_her_on_the_same_slots() {
    // Three wrapped streams of 40 slots; valid counts, PSER statistics and every factor.
    let mut st = store(120, 3);
    for chunk in 0..4u32 {
        let steps: Vec<Step> = (0..3u16)
            .flat_map(|e| stream(e, chunk * 25, 25, 7, 45, 17 + e as u64))
            .collect();
        st.ingest(&batch_of(2, &steps)).unwrap();
    }
    let mut relabelled = 0;
    let mut raised = 0;
    for round in 0..4 {
        for i in 0..6 {
            let f = full_store(&st);
            let rings = Rings::new(f.sub, f.fills.clone(), &f.done).unwrap();
            let slots_view = HerSlots {
                rings: &rings,
                graphs: &f.graphs,
                option_choice: &f.option_choice,
                desired: &f.desired,
            };
            let mut tree = st.policy_tree(i).clone();
            let pser = st.pser(i).clone();
            let seed = 1000 * round + i as u64;
            let mut ref_rng = ChaCha8Rng::seed_from_u64(seed);
            let ref_slots = tree.sample(64, &mut ref_rng);
            let pser_ref = (pser.mean() != 0.0).then_some(&pser);
            let cfg = st.settings().her;
            let want = relabel(
                &slots_view,
                &ref_slots,
                i,
                &f.valid,
                pser_ref,
                &cfg,
                &mut || ref_rng.random::<f64>(),
            );
            drop(rings);

            let b = st
                .sample_policy(i, 64, &mut ChaCha8Rng::seed_from_u64(seed))
                .unwrap();
            assert_eq!(
                b.sampled.slots, ref_slots,
                "round {round} factor {i}: same PER draws"
            );
            assert_eq!(b.her, want, "round {round} factor {i}");
            // The raises land in tree i exactly as algo::her listed them.
            let (s, p): (Vec<usize>, Vec<f64>) = want.priority_updates.iter().copied().unzip();
            tree.update(&s, &p);
            assert_eq!(st.policy_tree(i), &tree);
            // Steps carry the overrides (later writes win).
            let goals: HashMap<usize, SkillGoal> = want.goal_overrides().collect();
            let counters: HashMap<usize, f32> = want.counter_overrides.iter().copied().collect();
            for step in &b.steps {
                assert_eq!(
                    step.desired,
                    goals
                        .get(&step.slot)
                        .copied()
                        .unwrap_or(f.desired[step.slot])
                );
                let stored = st.counters(step.slot).1 as f32;
                assert_eq!(
                    step.counter_after,
                    counters.get(&step.slot).copied().unwrap_or(stored)
                );
                assert_eq!(step.achieved_parents, f.graphs[step.slot].row(i));
            }
            relabelled += want.groups.len();
            raised += want.priority_updates.len();
            let td: Vec<f32> = (0..64).map(|k| ((k * 13 + i) % 17) as f32 * 0.2).collect();
            st.update_policy_priorities(i, &b.sampled, &td).unwrap();
        }
        st.ingest(&batch_of(
            2,
            &stream(round as u16 % 3, 200 + round as u32 * 10, 10, 7, 45, 99),
        ))
        .unwrap();
    }
    assert!(
        relabelled > 0 && raised > 0,
        "the comparison covered relabelling and priority raises"
    );
}

#[test]
fn clean_her_counters_cover_the_whole_relabelled_window() {
    let mut settings = skild_core::replay::ReplaySettings::reference(200, 2);
    settings.her_recompute_all_counters = true;
    let mut st = LowerReplay::new(cleaning_car(), settings).unwrap();
    st.ingest(&batch_of(
        1,
        &[stream(0, 0, 90, 8, 40, 6), stream(1, 0, 70, 5, 1000, 7)].concat(),
    ))
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut checked = 0;
    for i in 0..6 {
        let b = st.sample_policy(i, 64, &mut rng).unwrap();
        for step in b.steps.iter().filter(|s| s.relabelled) {
            let seg = st.segment(step.slot);
            let upto = seg.iter().position(|&s| s == step.slot).unwrap();
            // Sticky counter over the segment's first `k` steps for the new goal.
            let reached_in = |k: usize| {
                let hit = seg[..k]
                    .iter()
                    .any(|&s| st.graph(s).row(i) == step.desired.row.parents);
                f32::from(u8::from(hit))
            };
            assert_eq!(
                (step.counter_before, step.counter_after),
                (reached_in(upto), reached_in(upto + 1)),
                "factor {i} slot {} (counters before, after the step)",
                step.slot
            );
            checked += 1;
        }
    }
    assert!(checked > 50);
}

#[test]
fn a_stream_restarted_mid_episode_ends_its_unfinished_skill_at_the_cut() {
    let mut st = store(64, 2);
    // Skills of 4 steps: [0..3] ended, [4, 5] unfinished when the actor dies.
    st.ingest(&batch_of(1, &stream(0, 0, 6, 4, 100, 3)))
        .unwrap();
    // The restarted actor (same id) starts a new episode at step 0 on the same stream.
    st.ingest(&batch_of(1, &stream(0, 0, 5, 4, 100, 9)))
        .unwrap();
    let ring = st.ring_slots(0);
    assert!(
        st.is_segment_end(ring[5]),
        "the cut skill ends at its last step"
    );
    assert_eq!(st.segment(ring[4]), vec![ring[4], ring[5]]);
    assert_eq!(st.segment(ring[6]), ring[6..10].to_vec());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let b = st.sample_policy(0, 200, &mut rng).unwrap();
    let old = [ring[4], ring[5]];
    let mut crossing_checked = 0;
    for w in &b.windows {
        let slots: Vec<usize> = w.chain.iter().map(|&s| b.steps[s].slot).collect();
        if old.contains(&slots[0]) {
            assert!(
                slots.iter().all(|s| old.contains(s)),
                "window {slots:?} crosses the cut"
            );
            crossing_checked += 1;
        }
    }
    assert!(crossing_checked > 0);
}
