//! Save / load of the lower replay: a round trip restores every column, count, priority and
//! PSER statistic; a file that does not fit names the field (spec §2.6).

mod replay_support;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use replay_support::*;
use skild_core::replay::{LowerReplay, ReplayError, ReplaySettings};
use skild_envs::{spec_of, Graph};

fn filled_store() -> LowerReplay {
    let mut st = store(90, 3);
    for chunk in 0..3u32 {
        let steps: Vec<Step> = (0..3u16)
            .flat_map(|e| stream(e, chunk * 20, 20, 6, 33, 5 + e as u64))
            .collect();
        st.ingest(&batch_of(4, &steps)).unwrap();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let d = st.sample_dynamics(16, &mut rng).unwrap();
    st.write_back_graphs(&d.sampled, &[Graph::identity(6); 16])
        .unwrap();
    st.update_dynamics_priorities(&d.sampled, &vec![vec![0.7; 18]; 16])
        .unwrap();
    for i in 0..6 {
        let b = st.sample_policy(i, 16, &mut rng).unwrap();
        st.update_policy_priorities(i, &b.sampled, &[0.5 + i as f32; 16])
            .unwrap();
    }
    st
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("skild-replay-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Every column, count, priority and PSER statistic of `back` equals `st`'s.
fn assert_same_contents(st: &LowerReplay, back: &LowerReplay) {
    assert_eq!(back.len(), st.len());
    assert_eq!(back.streams(), st.streams());
    assert_eq!(back.counts(), st.counts());
    for s in 0..st.num_slots() {
        assert_eq!(
            (back.obs(s), back.next_obs(s), back.action(s)),
            (st.obs(s), st.next_obs(s), st.action(s))
        );
        assert_eq!(
            (back.skill(s), back.counters(s), back.flags(s)),
            (st.skill(s), st.counters(s), st.flags(s))
        );
        assert_eq!(
            (back.graph(s), back.true_graph(s)),
            (st.graph(s), st.true_graph(s))
        );
        assert_eq!(back.episode_step(s), st.episode_step(s));
        assert_eq!(back.env_reward(s, 1), st.env_reward(s, 1));
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(1.0);
        assert!(
            close(back.dynamics_tree().stored(s), st.dynamics_tree().stored(s)),
            "slot {s}"
        );
        for i in 0..6 {
            assert!(
                close(back.policy_tree(i).stored(s), st.policy_tree(i).stored(s)),
                "tree {i} slot {s}"
            );
        }
    }
    assert_eq!(
        back.dynamics_tree().max_prio(),
        st.dynamics_tree().max_prio()
    );
    for i in 0..6 {
        assert_eq!(back.policy_tree(i).max_prio(), st.policy_tree(i).max_prio());
        assert_eq!(back.pser(i).td_error, st.pser(i).td_error);
        assert!((back.pser(i).mean() - st.pser(i).mean()).abs() < 1e-12);
    }
}

#[test]
fn save_load_round_trip_restores_the_whole_store() {
    let st = filled_store();
    let path = tmp("round_trip.rpl");
    st.save(&path).unwrap();
    let back = LowerReplay::load(&path, cleaning_car(), st.settings().clone()).unwrap();
    assert_same_contents(&st, &back);
    // Both continue identically: same slots for the next batch and the next samples.
    let (mut a, mut b) = (st.clone(), back);
    let more = batch_of(4, &stream(1, 500, 9, 6, 33, 77));
    assert_eq!(a.ingest(&more).unwrap(), b.ingest(&more).unwrap());
    let pa = a
        .sample_policy(3, 32, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    let pb = b
        .sample_policy(3, 32, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(pa.sampled.slots, pb.sampled.slots);
    assert_eq!(pa.her.groups, pb.her.groups);
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn loading_a_file_that_does_not_fit_names_the_field() {
    let st = filled_store();
    let path = tmp("mismatch.rpl");
    st.save(&path).unwrap();
    let err =
        LowerReplay::load(&path, cleaning_car(), ReplaySettings::reference(120, 3)).unwrap_err();
    assert!(
        matches!(&err, ReplayError::Checkpoint { field, .. } if field == "capacity"),
        "{err}"
    );
    let thawing = spec_of("thawing").unwrap();
    let err = LowerReplay::load(&path, thawing, ReplaySettings::reference(90, 3)).unwrap_err();
    assert!(err.to_string().contains("`env`"), "{err}");
    // Truncated: the last blob is short.
    let bytes = std::fs::read(&path).unwrap();
    let cut = tmp("cut.rpl");
    std::fs::write(&cut, &bytes[..bytes.len() - 5]).unwrap();
    let err = LowerReplay::load(&cut, cleaning_car(), st.settings().clone()).unwrap_err();
    assert!(
        err.to_string().contains("pser_mean_log_5") && err.to_string().contains("truncated"),
        "{err}"
    );
    std::fs::write(&cut, b"not a replay file at all").unwrap();
    assert!(
        LowerReplay::load(&cut, cleaning_car(), st.settings().clone())
            .unwrap_err()
            .to_string()
            .contains("magic")
    );
    let missing =
        LowerReplay::load(&tmp("absent.rpl"), cleaning_car(), st.settings().clone()).unwrap_err();
    assert!(matches!(missing, ReplayError::Io { .. }));
    std::fs::remove_file(&path).unwrap();
    std::fs::remove_file(&cut).unwrap();
}

#[test]
fn a_partly_filled_store_saves_only_its_filled_slots_and_loads_back_the_same() {
    // 3 streams of 40 transitions in 4 rings; the fourth ring is never used.
    let partly_filled = |capacity: usize| {
        let mut st = store(capacity, 4);
        let steps: Vec<Step> = (0..3u16)
            .flat_map(|e| stream(e, 0, 40, 6, 33, 9 + e as u64))
            .collect();
        st.ingest(&batch_of(4, &steps)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..6 {
            let b = st.sample_policy(i, 16, &mut rng).unwrap();
            st.update_policy_priorities(i, &b.sampled, &[0.25 + i as f32; 16])
                .unwrap();
        }
        st
    };
    let mut sizes = Vec::new();
    for capacity in [1000, 4000] {
        let st = partly_filled(capacity);
        let path = tmp(&format!("partial-{capacity}.rpl"));
        st.save(&path).unwrap();
        sizes.push(std::fs::metadata(&path).unwrap().len() as i64);
        let back = LowerReplay::load(&path, cleaning_car(), st.settings().clone()).unwrap();
        assert_same_contents(&st, &back);
        std::fs::remove_file(&path).unwrap();
    }
    // The file grows with the data, not with the capacity (the header differs by a few digits).
    assert!((sizes[1] - sizes[0]).abs() < 64, "{sizes:?}");
}
