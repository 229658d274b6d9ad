//! Stepping allocates nothing: a counting global allocator watches `VecEnv::step` over the
//! Minecraft env across two auto-resets, and single-env steps of every env type.

use skild_envs::minecraft2d::Minecraft2d;
use skild_envs::vec_env::VecEnv;
use skild_envs::FactoredEnv;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn stepping_does_not_allocate() {
    let mut venv = VecEnv::new(Minecraft2d::new(0), 8, 1);
    let mut actions = vec![0u32; 8];
    let before = allocations();
    for t in 0..1100u32 {
        for (k, a) in actions.iter_mut().enumerate() {
            *a = (t * 7 + k as u32 * 3) % 9;
        }
        venv.step(&actions).unwrap();
    }
    assert_eq!(allocations(), before, "VecEnv::step allocated");
    assert_eq!(venv.envs()[0].step_count(), 100, "two resets happened");

    for id in skild_envs::ENV_IDS {
        let mut env = skild_envs::make_env(id, 0).unwrap();
        let n = env.spec().num_actions();
        let before = allocations();
        for t in 0..400 {
            env.step(t % n).unwrap();
        }
        assert_eq!(allocations(), before, "{id}: step allocated");
    }
}
