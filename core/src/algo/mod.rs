//! SkiLD learning maths as plain functions over batches (spec §2.4–§3.4, §2.6, §4A).
//!
//! - [`ring`]: slot arithmetic of the circular, segmented replay store (next / prev / segments).
//! - [`nstep`]: n-step windows and returns, tianshou semantics (§3.3).
//! - [`c51`]: C51 shifted support, projection and IS-weighted cross-entropy (§2.4, §4A.2).
//! - [`gae`], [`ppo`], [`grad_clip`]: GAE, masked PPO process step and loss (§2.5, §4A.4).
//! - [`sum_tree`], [`per`]: prioritised sampling with IS weights (§2.6).
//! - [`pser`], [`dynamics_priority`], [`running_window`]: priority updates of the policy and
//!   dynamics trees (§2.6).
//! - [`goal`], [`rewards`]: goal vectors, lower reward with adaptive DIAYN gate, upper novelty
//!   reward (§3.1, §3.2).
//! - [`her`]: lower HER relabelling with the priority raise (§3.4).

pub mod c51;
pub mod dynamics_priority;
pub mod gae;
pub mod goal;
pub mod grad_clip;
pub mod her;
pub mod nstep;
pub mod per;
pub mod ppo;
pub mod pser;
pub mod rewards;
pub mod ring;
pub mod running_window;
pub mod sum_tree;
