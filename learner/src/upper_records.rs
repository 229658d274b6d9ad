//! Skill-level (upper) records rebuilt from the lower stream as it arrives (spec §4.2): a record
//! starts at a transition flagged `option_resample` and ends at `skill_done`; it keeps the replay
//! slots it covers so its reward is recomputed at update time from the current graphs and
//! counts (§3.1). Records are released to the on-policy list when their env episode ends (the
//! reference pushes upper data at episode boundaries) and only while the upper policy trains.

use serde::{Deserialize, Serialize};
use skild_core::transition::{Column, TransitionBatch, TransitionFlags};
use skild_envs::GraphRow;
use std::collections::HashMap;

/// One skill decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpperRecord {
    /// Compact observation at skill start.
    pub obs: Vec<u8>,
    /// Compact observation at skill end.
    pub obs_next: Vec<u8>,
    /// Desired row of the skill.
    pub row: GraphRow,
    /// Diversity index.
    pub z: u8,
    /// Replay slots of the skill's transitions, in order.
    pub slots: Vec<usize>,
    /// Env terminated at skill end.
    pub terminated: bool,
    /// Env truncated at skill end.
    pub truncated: bool,
    /// Sticky reached counter at the end: was the row induced at least once?
    pub reached_once: bool,
}

/// Per-stream bookkeeping of records in progress.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct UpperRecorder {
    #[serde(with = "skild_core::serde_pairs")]
    open: HashMap<(u32, u16), UpperRecord>,
    #[serde(with = "skild_core::serde_pairs")]
    episode: HashMap<(u32, u16), Vec<UpperRecord>>,
    /// Finished episodes' records since the last upper update (on-policy data).
    ready: Vec<Vec<UpperRecord>>,
}

impl UpperRecorder {
    /// Follow a batch that the replay stored at `slots`; `on_policy` says whether the upper
    /// policy was training while it was collected. Returns the skills that ended (for the
    /// adaptive DIAYN statistics).
    pub fn observe(
        &mut self,
        batch: &TransitionBatch,
        slots: &[usize],
        on_policy: bool,
    ) -> Vec<(GraphRow, bool)> {
        let actor = batch.header().actor_id;
        let envs = batch.col(Column::Env);
        let mut ended = Vec::new();
        for (k, t) in batch.iter().enumerate() {
            let env = u16::from_le_bytes([envs[2 * k], envs[2 * k + 1]]);
            let key = (actor, env);
            let rec = t.record();
            let flags: TransitionFlags = rec.flags;
            let row = GraphRow {
                factor: rec.skill.factor,
                parents: rec.skill.parents,
            };
            if flags.option_resample || !self.open.contains_key(&key) {
                // A record without its start (stream joined mid-skill) is still a decision of
                // the same skill; it starts here.
                self.open.insert(
                    key,
                    UpperRecord {
                        obs: rec.obs.to_vec(),
                        obs_next: Vec::new(),
                        row,
                        z: rec.skill.z,
                        slots: Vec::new(),
                        terminated: false,
                        truncated: false,
                        reached_once: false,
                    },
                );
            }
            let open = self.open.get_mut(&key).expect("inserted above");
            open.slots.push(slots[k]);
            if flags.skill_done {
                let mut done = self.open.remove(&key).expect("open record");
                done.obs_next = rec.next_obs.to_vec();
                done.terminated = flags.terminated;
                done.truncated = flags.truncated;
                done.reached_once = rec.counter_after >= 1;
                ended.push((done.row, done.reached_once));
                self.episode.entry(key).or_default().push(done);
            }
            if flags.terminated || flags.truncated {
                let records = self.episode.remove(&key).unwrap_or_default();
                if on_policy && !records.is_empty() {
                    self.ready.push(records);
                }
            }
        }
        ended
    }

    /// Forget everything collected so far (a learner switching on starts from fresh data).
    pub fn clear_ready(&mut self) {
        self.ready.clear();
    }

    /// Take the finished episodes' records (one inner list per episode, chronological).
    pub fn take_ready(&mut self) -> Vec<Vec<UpperRecord>> {
        std::mem::take(&mut self.ready)
    }

    /// Records waiting for an update.
    pub fn ready_len(&self) -> usize {
        self.ready.iter().map(Vec::len).sum()
    }
}
