//! Properties of the mini-behavior envs (`shared/spec/envs.md` §1–§4): state round trips,
//! invariants under random play, graph diagonal, truncation, error handling, and the public
//! traces' per-step `state` (trace-format.md §6) reproduced by `get_state`.

use proptest::prelude::*;
use serde_json::{json, Value};
use skild_envs::mini_behavior::{CleaningCar, InstallingPrinter, Thawing};
use skild_envs::trace::read_episodes;
use skild_envs::{EnvError, FactoredEnv};

const ENVS: [&str; 3] = ["installing_printer", "thawing", "cleaning_car"];

fn make(id: &str, seed: u64) -> Box<dyn FactoredEnv> {
    match id {
        "installing_printer" => Box::new(InstallingPrinter::new(seed)),
        "thawing" => Box::new(Thawing::new(seed)),
        _ => Box::new(CleaningCar::new(seed)),
    }
}

fn obs(env: &dyn FactoredEnv) -> Vec<u8> {
    let mut v = vec![0; env.spec().num_vars()];
    env.observe(&mut v);
    v
}

/// Check the state invariants through the public JSON state.
fn check_invariants(env: &dyn FactoredEnv) -> Result<(), TestCaseError> {
    let s = env.get_state();
    let (w, h) = (s["width"].as_u64().unwrap(), s["height"].as_u64().unwrap());
    let interior = |p: &Value| {
        let (x, y) = (p[0].as_u64().unwrap(), p[1].as_u64().unwrap());
        x >= 1 && y >= 1 && x + 1 < w && y + 1 < h
    };
    prop_assert!(
        interior(&s["agent"]["pos"]),
        "agent off the interior: {}",
        s["agent"]
    );
    let o = obs(env);
    let spec = env.spec();
    let mut var = 0;
    for (i, f) in spec.factors.iter().enumerate() {
        for (k, &n) in f.nvec.iter().enumerate() {
            prop_assert!(
                o[var + k] < n,
                "factor {} var {k} = {} >= {n}",
                f.name,
                o[var + k]
            );
        }
        if i > 0
            && s["objects"].as_array().unwrap().iter().any(|ob| {
                ob["cur_pos"] == json!([0, 0]) && ob["name"].as_str().unwrap().starts_with(f.name)
            })
        {
            prop_assert_eq!(
                &o[var..var + 2],
                &o[0..2],
                "held {} not observed at the agent",
                f.name
            );
        }
        var += f.nvec.len();
    }
    let mut slots = std::collections::HashMap::new();
    for c in s["cells"].as_array().unwrap() {
        for l in 0..3 {
            if let Some(name) = c["dims"][l][1].as_str() {
                prop_assert!(
                    slots
                        .insert(name.to_string(), (c["x"].clone(), c["y"].clone()))
                        .is_none(),
                    "{name} in two slots"
                );
            }
        }
    }
    for ob in s["objects"].as_array().unwrap() {
        let name = ob["name"].as_str().unwrap();
        for (k, v) in ob["states"].as_object().unwrap() {
            if let Some(level) = v.as_u64() {
                prop_assert!(level <= 5, "{name}.{k} = {level}");
            }
        }
        if ob["furniture"] == json!(true) {
            continue;
        }
        if ob["cur_pos"] == json!([0, 0]) {
            prop_assert!(!slots.contains_key(name), "held {name} still in a cell");
        } else {
            prop_assert!(interior(&ob["cur_pos"]), "{name} off the interior");
            prop_assert_eq!(
                slots.get(name),
                Some(&(ob["cur_pos"][0].clone(), ob["cur_pos"][1].clone()))
            );
        }
    }
    Ok(())
}

fn env_and_actions() -> impl Strategy<Value = (usize, u64, Vec<usize>)> {
    (0..3usize, any::<u64>()).prop_flat_map(|(e, seed)| {
        let n = make(ENVS[e], 0).spec().num_actions();
        (Just(e), Just(seed), prop::collection::vec(0..n, 0..400))
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn random_play_keeps_invariants_and_truncates_at_the_horizon((e, seed, actions) in env_and_actions()) {
        let mut env = make(ENVS[e], seed);
        let horizon = env.spec().horizon;
        for (i, &a) in actions.iter().enumerate() {
            if env.step_count() >= horizon {
                env.reset(seed ^ i as u64);
            }
            let info = env.step(a).unwrap();
            prop_assert_eq!(info.truncated, env.step_count() == horizon);
            prop_assert!(!info.terminated);
            for f in 0..env.spec().num_factors() {
                prop_assert!(info.graph.get(f, f), "graph diagonal ({f}, {f}) unset");
            }
            if let Some(rows) = env.variable_graph() {
                for (r, bits) in rows.iter().enumerate() {
                    prop_assert!(bits >> r & 1 == 1);
                }
            }
            check_invariants(env.as_ref())?;
        }
    }

    #[test]
    fn state_round_trips_after_a_random_prefix((e, seed, actions) in env_and_actions(), split in 0..400usize) {
        let (prefix, rest) = actions.split_at(split.min(actions.len()));
        let mut a = make(ENVS[e], seed);
        for &x in prefix {
            if a.step_count() >= a.spec().horizon {
                a.reset(seed);
            }
            a.step(x).unwrap();
        }
        let state = a.get_state();
        let mut b = make(ENVS[e], seed.wrapping_add(1));
        b.set_state(&state).unwrap();
        prop_assert_eq!(b.get_state(), state);
        prop_assert_eq!(obs(b.as_ref()), obs(a.as_ref()));
        for &x in rest.iter().take((a.spec().horizon - a.step_count()) as usize) {
            let ia = a.step(x).unwrap();
            let results: Vec<u8> = a.last_draws().iter().map(|d| d.result).collect();
            b.force_draws(&results);
            let ib = b.step(x).unwrap();
            prop_assert_eq!(ia, ib);
            prop_assert_eq!(a.last_draws(), b.last_draws());
            prop_assert_eq!(obs(a.as_ref()), obs(b.as_ref()));
            prop_assert_eq!(a.variable_graph(), b.variable_graph());
        }
        prop_assert_eq!(a.get_state(), b.get_state());
    }
}

#[test]
fn invalid_actions_are_errors_and_change_nothing() {
    for id in ENVS {
        let mut env = make(id, 3);
        env.step(2).unwrap();
        let before = env.get_state();
        let n = env.spec().num_actions();
        assert_eq!(
            env.step(n).unwrap_err(),
            EnvError::InvalidAction {
                env: id,
                action: n,
                num_actions: n
            }
        );
        assert_eq!(env.get_state(), before);
    }
}

/// Thawing: open the fridge, take the fish, and force a drop layer the front cell does not offer.
#[test]
fn a_bad_forced_draw_is_an_error_and_leaves_the_env_unchanged() {
    let mut env = Thawing::new(0);
    // from (3,6) facing east: turn north, forward to (3,5) facing the fridge cell (3,4)
    for a in [0, 2, 3, 6, 1, 1] {
        env.step(a).unwrap();
    }
    let before = env.get_state();
    env.force_draws(&[2]);
    // now facing south, (3,6) is empty floor: only layer 0 is valid
    assert_eq!(
        env.step(8).unwrap_err(),
        EnvError::BadForcedDraw {
            options: vec![0],
            result: 2
        }
    );
    assert_eq!(env.get_state(), before);
    env.force_draws(&[0]);
    env.step(8).unwrap();
    assert_eq!(env.last_draws().len(), 1);
    assert_eq!(env.last_draws()[0].options(), &[0]);
    let mut o = vec![0; 18];
    env.observe(&mut o);
    assert_eq!(
        &o[12..15],
        &[3, 6, 5],
        "fish dropped in front of the agent, still frozen"
    );
}

fn field_of(e: EnvError) -> String {
    match e {
        EnvError::InvalidState { field, .. } => field,
        other => panic!("expected InvalidState, got {other:?}"),
    }
}

/// A named corruption of a valid state.
type Edit = Box<dyn Fn(&mut Value)>;

#[test]
fn invalid_states_name_the_field() {
    let env = CleaningCar::new(0);
    let good = env.get_state();
    let cases: Vec<(&str, Edit)> = vec![
        (
            "objects[0].name",
            Box::new(|s| s["objects"][0]["name"] = json!("truck_0")),
        ),
        (
            "objects[rag_0].cur_pos",
            Box::new(|s| s["objects"][1]["cur_pos"] = json!([12, 3])),
        ),
        (
            "objects[rag_0].states.soakable",
            Box::new(|s| s["objects"][1]["states"]["soakable"] = json!(9)),
        ),
        (
            "objects[rag_0].states.soakable",
            Box::new(|s| s["objects"][1]["states"]["soakable"] = json!("wet")),
        ),
        (
            "objects[car_0].type",
            Box::new(|s| s["objects"][0]["type"] = json!("bus")),
        ),
        (
            "objects[rag_0].inside_of",
            Box::new(|s| s["objects"][1]["inside_of"] = json!("soap_0")),
        ),
        ("agent.dir", Box::new(|s| s["agent"]["dir"] = json!(4))),
        ("agent.pos", Box::new(|s| s["agent"]["pos"] = json!([6, 5]))),
        (
            "agent.carrying[0]",
            Box::new(|s| s["agent"]["carrying"] = json!(["rag_0"])),
        ),
        (
            "stage_checkpoints.wash_dog",
            Box::new(|s| s["stage_checkpoints"]["wash_dog"] = json!({})),
        ),
        ("width", Box::new(|s| s["width"] = json!(30))),
        (
            "walls",
            Box::new(|s| {
                s["walls"]
                    .as_array_mut()
                    .unwrap()
                    .pop()
                    .map(|_| ())
                    .unwrap()
            }),
        ),
    ];
    for (field, edit) in cases {
        let mut s = good.clone();
        edit(&mut s);
        let mut env = CleaningCar::new(0);
        env.step(1).unwrap();
        let before = env.get_state();
        assert_eq!(
            field_of(env.set_state(&s).unwrap_err()),
            field,
            "edit of {field}"
        );
        assert_eq!(
            env.get_state(),
            before,
            "a failed set_state changed the env ({field})"
        );
    }
    // the soap also listed in the rag's slot: two objects claim one slot / one object two slots
    let mut s = good.clone();
    let cells = s["cells"].as_array_mut().unwrap();
    let soap_cell = cells
        .iter()
        .position(|c| c["dims"][2][1] == json!("soap_0"))
        .unwrap();
    cells[soap_cell]["dims"][1][1] = json!("soap_0");
    assert!(field_of(CleaningCar::new(0).set_state(&s).unwrap_err()).starts_with("cells["));
    // a carried object must sit at (0, 0)
    let mut s = good.clone();
    s["agent"]["carrying"] = json!(["soap_0"]);
    assert_eq!(
        field_of(CleaningCar::new(0).set_state(&s).unwrap_err()),
        "agent.carrying[0]"
    );
}

/// `get_state` reproduces the traces' `initial_state` and per-step `state` exactly.
#[test]
fn public_trace_states_are_reproduced() {
    let shared =
        skild_envs::find_shared_dir(env!("CARGO_MANIFEST_DIR").as_ref()).expect("shared/ dir");
    for id in ENVS {
        let path = shared.join("traces").join(format!("{id}.jsonl"));
        for ep in read_episodes(&path).unwrap() {
            let ep = ep.unwrap();
            let mut env = make(id, 0);
            env.set_state(&ep.initial_state).unwrap();
            assert_eq!(
                env.get_state(),
                ep.initial_state,
                "{id} episode {}: initial_state",
                ep.episode_index
            );
            for step in &ep.steps {
                let results: Vec<u8> = step.rng.iter().map(|d| d.result as u8).collect();
                env.force_draws(&results);
                env.step(step.action as usize).unwrap();
                let want = step
                    .state
                    .as_ref()
                    .expect("public traces carry per-step state");
                let got = env.get_state();
                let objects: serde_json::Map<String, Value> = got["objects"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|o| {
                        let keep = ["cur_pos", "dim", "inside_of", "contains", "states"];
                        let m: serde_json::Map<String, Value> = keep
                            .iter()
                            .map(|k| (k.to_string(), o.get(*k).cloned().unwrap_or(Value::Null)))
                            .collect();
                        (o["name"].as_str().unwrap().to_string(), Value::Object(m))
                    })
                    .collect();
                let ours = json!({
                    "step_count": got["step_count"], "agent": got["agent"], "objects": objects,
                    "env_vars": got["env_vars"], "stage_checkpoints": got["stage_checkpoints"],
                });
                assert_eq!(
                    &ours, want,
                    "{id} episode {} step {}",
                    ep.episode_index, step.t
                );
            }
        }
    }
}

/// Paths (object keys / array indices) of every leaf of a JSON value.
fn leaves(v: &Value, path: &mut Vec<Value>, out: &mut Vec<Vec<Value>>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                path.push(json!(k));
                leaves(x, path, out);
                path.pop();
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(json!(i));
                leaves(x, path, out);
                path.pop();
            }
        }
        _ => out.push(path.clone()),
    }
}

fn leaf_mut<'a>(v: &'a mut Value, path: &[Value]) -> &'a mut Value {
    path.iter().fold(v, |v, k| match k {
        Value::String(s) => &mut v[s.as_str()],
        _ => &mut v[k.as_u64().unwrap() as usize],
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Any single corrupted leaf is either rejected with `InvalidState` or gives a state the env
    /// can play from without panicking and without breaking the invariants.
    #[test]
    fn corrupted_states_are_rejected_or_playable(
        e in 0..3usize,
        prefix in prop::collection::vec(0..7usize, 0..60),
        pick in any::<prop::sample::Index>(),
        value in prop_oneof![(-2i64..12).prop_map(|i| json!(i)), any::<bool>().prop_map(|b| json!(b)),
                             Just(Value::Null), Just(json!("fish_0")), Just(json!("sink_0")), Just(json!([0, 0]))],
        after in prop::collection::vec(0..7usize, 0..40),
    ) {
        let mut env = make(ENVS[e], 1);
        for a in prefix {
            env.step(a).unwrap();
        }
        let mut state = env.get_state();
        let mut paths = Vec::new();
        leaves(&state, &mut Vec::new(), &mut paths);
        let path = pick.get(&paths).clone();
        *leaf_mut(&mut state, &path) = value;
        let mut fresh = make(ENVS[e], 2);
        match fresh.set_state(&state) {
            Err(EnvError::InvalidState { .. }) => {}
            Err(other) => prop_assert!(false, "unexpected error {other:?}"),
            Ok(()) => {
                prop_assert_eq!(fresh.get_state(), state.clone(), "accepted state does not round-trip");
                for a in after {
                    if fresh.step_count() >= fresh.spec().horizon {
                        break;
                    }
                    fresh.step(a).unwrap();
                    check_invariants(fresh.as_ref())?;
                }
            }
        }
    }
}

/// Counts this thread's allocations, to show the hot path allocates nothing.
struct CountingAlloc;

thread_local! {
    static ALLOCATIONS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { std::alloc::System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn no_alloc_run<E: FactoredEnv>(mut env: E) {
    let n = env.spec().num_actions() as u64;
    let mut obs = [0u8; 18];
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    let before = ALLOCATIONS.with(|a| a.get());
    for i in 0..2000u64 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let info = env.step((x % n) as usize).unwrap();
        env.observe(&mut obs[..env.spec().num_vars()]);
        if info.truncated {
            env.reset(i);
        }
    }
    let after = ALLOCATIONS.with(|a| a.get());
    assert_eq!(
        after - before,
        0,
        "{}: step/observe/reset allocated",
        env.spec().id
    );
}

#[test]
fn step_observe_and_reset_do_not_allocate() {
    no_alloc_run(InstallingPrinter::new(0));
    no_alloc_run(Thawing::new(0));
    no_alloc_run(CleaningCar::new(0));
}
