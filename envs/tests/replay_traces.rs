//! Every public reference trace replays exactly: observations, all tasks' rewards, success and
//! stage fields, done flags, random draws and ground-truth graphs (trace-format.md §8).

use skild_envs::replay::replay_file;
use std::path::PathBuf;

fn trace(env: &str) -> PathBuf {
    let shared = skild_envs::find_shared_dir(env!("CARGO_MANIFEST_DIR").as_ref()).expect(
        "shared/ with the reference traces not found beside the checkout (set SKILD_SHARED)",
    );
    shared.join("traces").join(format!("{env}.jsonl"))
}

fn assert_all_match(env: &str) {
    let report = replay_file(&trace(env)).unwrap_or_else(|e| panic!("{env}: {e}"));
    assert_eq!(
        report.episodes.len(),
        20,
        "{env}: expected the 20 public episodes"
    );
    if let Some(bad) = report.first_mismatch() {
        panic!(
            "{env}: {}/{} episodes match; episode {} (seed {}): {}",
            report.matched(),
            report.episodes.len(),
            bad.episode_index,
            bad.seed,
            bad.mismatch.as_ref().unwrap()
        );
    }
}

#[test]
fn installing_printer_traces_match() {
    assert_all_match("installing_printer");
}

#[test]
fn thawing_traces_match() {
    assert_all_match("thawing");
}

#[test]
fn cleaning_car_traces_match() {
    assert_all_match("cleaning_car");
}

#[test]
fn minecraft2d_traces_match() {
    assert_all_match("minecraft2d");
}

/// The replayer finds a corrupted field at the right step and names it (it cannot pass blindly).
#[test]
fn corrupted_trace_fields_are_reported_at_their_step() {
    let path = trace("cleaning_car");
    let ep = skild_envs::trace::read_episodes(&path)
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    let check = |ep: &skild_envs::trace::TraceEpisode, step: usize, what: &str| {
        let result = skild_envs::replay::replay_episode(ep).unwrap();
        let m = result
            .mismatch
            .unwrap_or_else(|| panic!("corruption of {what} not found"));
        assert_eq!(m.step, Some(step), "{m}");
        assert!(m.what.starts_with(what), "{m}");
        assert_eq!(result.steps_checked, step);
    };
    let mut bad = ep.clone();
    bad.steps[5].rewards.insert("clean_car".into(), 7.0);
    check(&bad, 5, "rewards[clean_car]");
    let mut bad = ep.clone();
    bad.steps[9].factor_graph[5][0] ^= 1;
    check(&bad, 9, "factor_graph row rag");
    let mut bad = ep.clone();
    bad.steps[11].obs.get_mut("agent").unwrap()[2] = 9;
    check(&bad, 11, "obs[agent]");
    let mut bad = ep.clone();
    bad.steps[3].truncated = true;
    check(&bad, 3, "truncated");
    let mut bad = ep;
    bad.initial_obs.get_mut("car").unwrap()[0] = 0;
    let result = skild_envs::replay::replay_episode(&bad).unwrap();
    assert_eq!(result.mismatch.unwrap().step, None);
}
