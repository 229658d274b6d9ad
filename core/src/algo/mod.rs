//! SkiLD learning maths as plain functions over batches (spec §2.4–§3.4, §2.6, §4A).
//!
//! - [`nstep`]: n-step windows and returns, tianshou semantics (§3.3).
//! - [`c51`]: C51 shifted support, projection and IS-weighted cross-entropy (§2.4, §4A.2).
//! - [`gae`], [`ppo`], [`grad_clip`]: GAE, masked PPO process step and loss (§2.5, §4A.4).
//! - [`pser`], [`dynamics_priority`]: priority updates of the policy and dynamics trees (§2.6);
//!   the trees themselves and the ring arithmetic live in [`crate::replay`].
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
pub mod ppo;
pub mod pser;
pub mod rewards;
