//! Rule-level tests of the Minecraft env (`envs.md` §5.4–§5.6, §7 "Minecraft" trace facts).

use super::*;

const DOWN: usize = 0;
const UP: usize = 1;
const LEFT: usize = 2;
const RIGHT: usize = 3;
const CRAFT_STICK: usize = 5;
const CRAFT_WOODAXE: usize = 6;
const CRAFT_STONEAXE: usize = 7;

fn names() -> Vec<&'static str> {
    SPEC.factor_names()
}

fn obs(env: &Minecraft2d) -> [u8; NUM_VARS] {
    let mut o = [0; NUM_VARS];
    env.observe(&mut o);
    o
}

/// Non-trivial factor-graph rows as text, e.g. `["agent, action -> agent"]`.
fn rows(info: &StepInfo) -> Vec<String> {
    let n = names();
    (0..NUM_FACTORS)
        .filter(|&i| info.graph.graph_row(i).is_nontrivial())
        .map(|i| info.graph.graph_row(i).to_text(&n))
        .collect()
}

fn run(env: &mut Minecraft2d, actions: &[usize]) -> StepInfo {
    let mut last = None;
    for &a in actions {
        last = Some(env.step(a).unwrap());
    }
    last.unwrap()
}

/// From the reset pose (2,7) facing DOWN: walk to (2,5), bump into wood1 at (2,4), collect it.
fn collect_wood1(env: &mut Minecraft2d) -> StepInfo {
    run(env, &[DOWN, DOWN, DOWN, 4])
}

#[test]
fn reset_layout_and_observation() {
    let env = Minecraft2d::new(7);
    let o = obs(&env);
    assert_eq!(&o[..3], &[2, 7, 0]);
    assert_eq!(&o[3..5], &[5, 2], "gold");
    assert_eq!(&o[23..25], &[7, 3], "workshop");
    assert!(o[25..].iter().all(|&c| c == 0));
    assert_eq!(SPEC.num_vars(), NUM_VARS);
    assert_eq!(SPEC.flat_dim(), 276);
    assert_eq!(VAR_FACTOR[24], 11);
    assert_eq!(VAR_FACTOR[25], 12);
    assert_eq!(VAR_FACTOR[33], 20);
}

#[test]
fn moves_set_direction_and_name_only_the_action() {
    let mut env = Minecraft2d::new(0);
    let info = env.step(DOWN).unwrap();
    assert_eq!(&obs(&env)[..3], &[2, 6, 0]);
    assert_eq!(rows(&info), ["agent, action -> agent"]);
    assert_eq!(env.variable_graph().unwrap()[1], 1 << 1 | 1 << ACTION_COL);
    assert_eq!(env.variable_graph().unwrap()[2], 1 << 2, "dir unchanged");
    // (2,5) is free, (2,4) holds wood1: the second DOWN moves, the third is blocked.
    run(&mut env, &[DOWN]);
    let blocked = env.step(DOWN).unwrap();
    assert_eq!(&obs(&env)[..3], &[2, 5, 0]);
    assert_eq!(
        blocked.graph,
        Graph::identity(NUM_FACTORS),
        "blocked move keeping the direction"
    );
    let turn = env.step(LEFT).unwrap();
    assert_eq!(&obs(&env)[..3], &[1, 5, 2]);
    assert_eq!(env.variable_graph().unwrap()[0], 1 | 1 << ACTION_COL);
    assert_eq!(env.variable_graph().unwrap()[2], 1 << 2 | 1 << ACTION_COL);
    assert_eq!(rows(&turn), ["agent, action -> agent"]);
    // Blocked by the boundary at x = 0 without a direction change: identity graph.
    run(&mut env, &[RIGHT]);
    let info = run(&mut env, &[LEFT, LEFT]);
    assert_eq!(&obs(&env)[..3], &[1, 5, 2]);
    assert_eq!(info.graph, Graph::identity(NUM_FACTORS));
}

#[test]
fn collecting_wood_gives_the_entity_row_without_inventory_edges() {
    let mut env = Minecraft2d::new(0);
    let info = collect_wood1(&mut env);
    let o = obs(&env);
    assert_eq!(&o[entity_var(7)..entity_var(7) + 2], &[0, 0], "wood1 gone");
    assert_eq!(o[inventory_var(inventory_slot(WOOD))], 1);
    assert_eq!(rows(&info), ["agent, wood1, action -> wood1"]);
    // Nothing left in front: a second USE does nothing.
    assert_eq!(env.step(4).unwrap().graph, Graph::identity(NUM_FACTORS));
}

#[test]
fn stone_needs_a_woodaxe_and_crafting_works_facing_any_thing() {
    let mut env = Minecraft2d::new(0);
    // Agent (2,7) faces DOWN; stone0 is at (3,7): turn RIGHT (blocked by it) and USE without a tool.
    let info = run(&mut env, &[RIGHT, 4]);
    assert_eq!(info.graph, Graph::identity(NUM_FACTORS));
    assert_eq!(obs(&env)[entity_var(9)], 3, "stone still there");
    // Crafting with no wood fails even while facing the stone.
    assert_eq!(
        env.step(CRAFT_STICK).unwrap().graph,
        Graph::identity(NUM_FACTORS)
    );
    // Get wood1, craft a stick facing the empty cell (fails), then facing wood0 at (3,5).
    let mut env = Minecraft2d::new(0);
    collect_wood1(&mut env);
    run(&mut env, &[LEFT]);
    assert_eq!(&obs(&env)[..3], &[1, 5, 2]);
    let craft = run(&mut env, &[RIGHT, CRAFT_STICK]); // back at (2,5) facing (3,5) = wood0
    assert_eq!(&obs(&env)[..3], &[2, 5, 3]);
    let o = obs(&env);
    assert_eq!(
        o[inventory_var(inventory_slot(STICK))],
        1,
        "crafted while facing a wood"
    );
    assert_eq!(o[inventory_var(inventory_slot(WOOD))], 0);
    assert_eq!(
        rows(&craft),
        ["agent, workshop, inventory_wood, inventory_stick, action -> inventory_stick"]
    );
}

#[test]
fn full_gold_plan_rewards_and_stages() {
    let mut env = Minecraft2d::new(0);
    collect_wood1(&mut env); // at (2,5) facing DOWN, wood 1
    let i = run(&mut env, &[RIGHT, 4]); // collect wood0 at (3,5)
    assert_eq!(rows(&i), ["agent, wood0, action -> wood0"]);
    let i = env.step(CRAFT_STICK).unwrap(); // facing nothing now → fails
    assert_eq!(i.graph, Graph::identity(NUM_FACTORS));
    // Step into (3,5), then to (3,4) facing grass0 at (3,3): crafting works facing the grass.
    run(&mut env, &[RIGHT, DOWN]);
    assert_eq!(&obs(&env)[..3], &[3, 4, 0]);
    let i = run(&mut env, &[CRAFT_STICK]);
    assert_eq!(i.tasks[0].stage_completion, 0);
    let i = env.step(CRAFT_WOODAXE).unwrap();
    assert_eq!(rows(&i), ["agent, workshop, inventory_wood, inventory_stick, inventory_woodaxe, action -> inventory_woodaxe"]);
    assert_eq!(i.tasks[0].stage_completion, 1);
    assert!((i.tasks[0].stage_reward - 1.0 / 6.0).abs() < 1e-6);
    assert_eq!(i.tasks[0].reward, 0.0);
    // Stone0 at (3,7): via (2,4) (wood1 is gone) up to (2,7), then face RIGHT.
    run(&mut env, &[LEFT, UP, UP, UP]);
    assert_eq!(&obs(&env)[..2], &[2, 7]);
    let i = run(&mut env, &[RIGHT, 4]);
    assert_eq!(
        rows(&i),
        ["agent, stone0, inventory_woodaxe, action -> stone0"]
    );
    // Wood2 at (7,6): stand at (6,6) facing RIGHT. Path (2,7)→(2,6)→(6,6).
    run(&mut env, &[DOWN, RIGHT, RIGHT, RIGHT, RIGHT]);
    assert_eq!(&obs(&env)[..3], &[6, 6, 3]);
    run(&mut env, &[4, CRAFT_STICK]); // wood2 collected; now facing nothing → stick fails
    assert_eq!(obs(&env)[inventory_var(inventory_slot(STICK))], 0);
    // Face the workshop at (7,3) from (6,3).
    run(&mut env, &[DOWN, DOWN, DOWN, RIGHT]);
    assert_eq!(&obs(&env)[..3], &[6, 3, 3]);
    run(&mut env, &[CRAFT_STICK]);
    let i = env.step(CRAFT_STONEAXE).unwrap();
    assert_eq!(rows(&i), ["agent, workshop, inventory_stone, inventory_stick, inventory_stoneaxe, action -> inventory_stoneaxe"]);
    assert_eq!(
        (i.tasks[0].stage_reward, i.tasks[0].stage_completion),
        (0.75, 4),
        "collectable with rocks in place"
    );
    // Rock3 at (5,3) is left of (6,3): remove it, step in, face the gold (5,2) DOWN, USE.
    let i = run(&mut env, &[LEFT, 4]);
    assert_eq!(
        rows(&i),
        ["agent, rock3, inventory_woodaxe, action -> rock3"]
    );
    assert_eq!(
        obs(&env)[inventory_var(inventory_slot(WOODAXE))],
        1,
        "woodaxe not consumed"
    );
    let i = run(&mut env, &[LEFT, DOWN, 4]);
    assert_eq!(
        rows(&i),
        ["agent, gold, inventory_stoneaxe, action -> gold"]
    );
    assert_eq!(
        i.tasks[0],
        TaskOutcome {
            reward: 1.0,
            success: true,
            stage_reward: 1.0,
            stage_completion: 5
        }
    );
    assert_eq!(&obs(&env)[3..5], &[0, 0]);
    // Reward stays 1 on every later step; truncation exactly at the horizon.
    while env.step_count() < SPEC.horizon - 1 {
        let i = env.step(UP).unwrap();
        assert_eq!(i.tasks[0].reward, 1.0);
        assert!(!i.truncated);
    }
    assert!(env.step(UP).unwrap().truncated);
}

#[test]
fn invalid_action_is_an_error_and_changes_nothing() {
    let mut env = Minecraft2d::new(0);
    let before = env.clone();
    assert!(matches!(
        env.step(9),
        Err(EnvError::InvalidAction { action: 9, .. })
    ));
    assert_eq!(env, before);
}

#[test]
fn render_shows_the_agent_and_y_up() {
    let env = Minecraft2d::new(0);
    let r = env.render();
    let ascii = r.to_ascii();
    let lines: Vec<&str> = ascii.lines().collect();
    assert_eq!(lines[0], "##########");
    // Env row y = 7 is render row 2: agent (2,7) facing DOWN, stone (3,7).
    assert_eq!(lines[2], "#.vs.....#");
    // Env row y = 2 is render row 7: rock, gold, rock at x = 4..6.
    assert_eq!(lines[7], "#...RGR..#");
    assert!(r.caption[1].contains("empty"));
}

#[test]
fn collectable_needs_a_path_or_both_axes() {
    let mut state = Minecraft2d::new(0).get_state();
    state["inventory"]["stoneaxe"] = serde_json::json!(1);
    state["entities"]["stone0"] = serde_json::json!([0, 0]);
    state.as_object_mut().unwrap().remove("cells");
    let mut env = Minecraft2d::new(0);
    env.set_state(&state).unwrap();
    // Stoneaxe only, every gold neighbour a rock: not collectable, k = 1.
    let t = env.step(UP).unwrap().tasks[0];
    assert_eq!((t.stage_completion, t.reward), (1, 0.0));
    assert!((t.stage_reward - 1.0 / 6.0).abs() < 1e-6);
    // With rock3 gone there is a path: collectable although no woodaxe is held.
    state["entities"]["rock3"] = serde_json::json!([0, 0]);
    env.set_state(&state).unwrap();
    let t = env.step(UP).unwrap().tasks[0];
    assert_eq!((t.stage_reward, t.stage_completion), (0.75, 4));
}
