//! The training episodes and skill executions of the stored batches, for the metric rows: the
//! learner counts them from what it stores, so every placement logs the same figures.

use std::collections::HashMap;

use skild_core::transition::{BatchView, TransitionFlags};

use crate::run_dir::metrics;

/// Training episodes and skill executions seen in the stored batches since the last metric row.
#[derive(Debug, Default)]
pub(super) struct EpisodeWindow {
    /// Per stream (actor, env slot): the open episode's task return, success and length.
    open: HashMap<(u32, u16), (f64, bool, u64)>,
    episodes: u64,
    returns: f64,
    successes: u64,
    lengths: u64,
    pub(super) skills: u64,
    pub(super) reached: u64,
}

impl EpisodeWindow {
    /// Follow the episodes of `batch` (task `task`'s reward and success bit).
    pub(super) fn observe(&mut self, batch: BatchView<'_>, task: usize) {
        let actor = batch.header().actor_id;
        for t in batch.iter() {
            let rec = t.record();
            let open = self.open.entry((actor, rec.env)).or_default();
            if rec.step == 0 {
                *open = (0.0, false, 0);
            }
            open.0 += f64::from(rec.rewards[task]);
            open.1 |= rec.task_success >> task & 1 == 1;
            open.2 += 1;
            let TransitionFlags {
                terminated,
                truncated,
                ..
            } = rec.flags;
            if terminated || truncated {
                let (ret, success, len) = std::mem::take(open);
                self.episodes += 1;
                self.returns += ret;
                self.successes += u64::from(success);
                self.lengths += len;
            }
        }
    }

    /// The window's metric values; the counts restart (open episodes go on).
    pub(super) fn take_scalars(&mut self) -> Vec<(&'static str, f64)> {
        let mut out = Vec::new();
        if self.episodes > 0 {
            let n = self.episodes as f64;
            out.push((metrics::EPISODIC_RETURN, self.returns / n));
            out.push((metrics::EPISODIC_LENGTH, self.lengths as f64 / n));
            out.push((metrics::TRAIN_SUCCESS, self.successes as f64 / n));
        }
        if self.skills > 0 {
            out.push((
                metrics::TRAIN_REACHED_GRAPH,
                self.reached as f64 / self.skills as f64,
            ));
        }
        let open = std::mem::take(&mut self.open);
        *self = EpisodeWindow {
            open,
            ..EpisodeWindow::default()
        };
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skild_core::transition::{BatchDims, Skill, TransitionBatch, TransitionRecord};
    use skild_envs::{spec_of, Graph, MAX_TASKS};

    #[test]
    fn the_episode_window_counts_episodes_returns_and_success_of_the_task() {
        let spec = spec_of("installing_printer").unwrap();
        let dims = BatchDims::of(spec);
        let obs = vec![0u8; spec.num_vars()];
        let mut batch = TransitionBatch::with_capacity(3, dims, 8);
        // Stream 0: a 3-step episode with reward −1, −1, 0 and success at its end; stream 1:
        // one step of an episode that stays open.
        for (env, step, reward, success, done) in [
            (0u16, 0u32, -1.0f32, false, false),
            (1, 0, -1.0, false, false),
            (0, 1, -1.0, false, false),
            (0, 2, 0.0, true, true),
        ] {
            let mut rewards = [0.0; MAX_TASKS];
            rewards[0] = reward;
            batch
                .push(&TransitionRecord {
                    env,
                    obs: &obs,
                    next_obs: &obs,
                    action: 0,
                    skill: Skill::default(),
                    counter_before: 0,
                    counter_after: 0,
                    graph: Graph::identity(3),
                    true_graph: Graph::identity(3),
                    rewards,
                    task_success: u8::from(success),
                    flags: TransitionFlags {
                        terminated: done,
                        ..TransitionFlags::default()
                    },
                    episode: 0,
                    step,
                })
                .unwrap();
        }
        let mut window = EpisodeWindow::default();
        window.observe(batch.as_view(), 0);
        let scalars: std::collections::BTreeMap<&str, f64> =
            window.take_scalars().into_iter().collect();
        assert_eq!(scalars[metrics::EPISODIC_RETURN], -2.0);
        assert_eq!(scalars[metrics::EPISODIC_LENGTH], 3.0);
        assert_eq!(scalars[metrics::TRAIN_SUCCESS], 1.0);
        assert!(!scalars.contains_key(metrics::TRAIN_REACHED_GRAPH));
        // The counts restart; the open episode of stream 1 goes on.
        assert!(window.take_scalars().is_empty());
        assert_eq!(window.open[&(3, 1)], (-1.0, false, 1));
    }
}
