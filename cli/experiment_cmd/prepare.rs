//! What every placement knows before it runs a job: the plan, each job's resolved config, the
//! store's records (checked whole: a damaged or disagreeing record stops the command here,
//! naming its file), and which jobs finished in the experiment directory.

use super::PlanArgs;
use crate::train_cmd::{GraphsFlag, RunConfigArgs};
use anyhow::{bail, Context, Result};
use skild_core::config::SkildConfig;
use skild_learner::experiment::{
    ExperimentDir, Job, JobKind, JobResult, JobState, Plan, ResolvedConfig, ResultStore,
};
use std::path::PathBuf;

/// A plan with its jobs, their configs and records.
pub struct Prepared {
    pub plan: Plan,
    pub plan_text: String,
    pub jobs: Vec<Job>,
    pub configs: Vec<ResolvedConfig>,
    pub store: Option<ResultStore>,
    /// The record of each job, where the store has one.
    pub recorded: Vec<Option<JobResult>>,
    pub exp: ExperimentDir,
}

/// The experiment directory of a plan: `--dir`, or /tmp/skild-experiments/<plan stem>.
pub fn experiment_dir(a: &PlanArgs) -> ExperimentDir {
    ExperimentDir::new(a.dir.clone().unwrap_or_else(|| {
        let stem = a
            .plan
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "experiment".into());
        PathBuf::from("/tmp/skild-experiments").join(stem)
    }))
}

/// The config `skild train` resolves for the job's first command: the same flags over the
/// defaults.
pub fn resolve_job_config(job: &Job) -> Result<ResolvedConfig> {
    let args = RunConfigArgs {
        env: Some(job.env.clone()),
        method: Some(job.method.parse().map_err(anyhow::Error::msg)?),
        task: job.task().map(str::to_string),
        steps: Some(job.steps),
        seed: Some(job.seed),
        durability: None,
        graphs: Some(match job.graphs.as_str() {
            "learned" => GraphsFlag::Learned,
            _ => GraphsFlag::GroundTruth,
        }),
        config: crate::config_args::ConfigArgs {
            files: job.configs.clone(),
            sets: Vec::new(),
        },
    };
    let cfg = args
        .resolve(&SkildConfig::default())
        .with_context(|| format!("resolving the config of job {}", job.id))?;
    Ok(ResolvedConfig::of(&cfg))
}

impl Prepared {
    /// Read the plan, resolve every job's config and look up every record; writes nothing.
    pub fn load(a: &PlanArgs) -> Result<Prepared> {
        let plan = Plan::load(&a.plan)?;
        let plan_text = std::fs::read_to_string(&a.plan)?;
        let jobs = plan.jobs();
        let configs: Vec<ResolvedConfig> =
            jobs.iter().map(resolve_job_config).collect::<Result<_>>()?;
        let store = a.store.as_ref().map(ResultStore::new);
        let mut recorded = vec![None; jobs.len()];
        if let Some(store) = &store {
            let defaults = ResolvedConfig::of(&SkildConfig::default());
            for (k, job) in jobs.iter().enumerate() {
                recorded[k] = store.lookup(&plan.name, job, &configs[k], &defaults)?;
            }
        }
        Ok(Prepared {
            plan,
            plan_text,
            jobs,
            configs,
            store,
            recorded,
            exp: experiment_dir(a),
        })
    }

    /// Make the store's plan folder and the experiment directory, both proven writable, and
    /// keep the plan beside each. Without a store a rerun must be of the same plan; with one,
    /// each finished job is checked by its config digest instead, so a plan may grow.
    pub fn open_for_writing(&self) -> Result<()> {
        if let Some(store) = &self.store {
            store.prepare(&self.plan.name)?;
        }
        let root = &self.exp.root;
        std::fs::create_dir_all(root)
            .with_context(|| format!("creating the experiment directory {}", root.display()))?;
        let probe = root.join(format!(".write-probe-{}", std::process::id()));
        std::fs::write(&probe, b"").with_context(|| {
            format!(
                "the experiment directory {} is not writable",
                root.display()
            )
        })?;
        let _ = std::fs::remove_file(&probe);
        match std::fs::read_to_string(self.exp.plan_file()) {
            Ok(kept) if kept != self.plan_text && self.store.is_none() => bail!(
                "{} holds another plan ({}); pass a new --dir for a changed plan, or --store",
                root.display(),
                self.exp.plan_file().display()
            ),
            Ok(kept) if kept == self.plan_text => {}
            _ => std::fs::write(self.exp.plan_file(), &self.plan_text)?,
        }
        std::fs::write(self.exp.plan_name_file(), format!("{}\n", self.plan.name))?;
        if let Some(store) = &self.store {
            store.keep_plan(&self.plan.name, &self.plan_text)?;
        }
        Ok(())
    }

    /// What job `k` needs to record its milestones, when it has any and there is a store.
    pub fn milestone_sink(&self, k: usize) -> Option<super::job::MilestoneSink> {
        let store = self.store.clone()?;
        let env = self
            .plan
            .env
            .iter()
            .find(|e| e.label() == self.jobs[k].label)?;
        (self.jobs[k].is_skills() && !env.milestones().is_empty()).then(|| {
            super::job::MilestoneSink {
                store,
                plan: self.plan.clone(),
                config: self.configs[k].clone(),
            }
        })
    }

    /// The skill job a task job runs on.
    pub fn needs(&self, k: usize) -> Option<usize> {
        match &self.jobs[k].kind {
            JobKind::Task {
                skills: Some(s), ..
            } => Some(*s),
            _ => None,
        }
    }

    /// Has job `k` a record, or (without a store) a `job.json`?
    pub fn is_done(&self, k: usize) -> bool {
        self.recorded[k].is_some()
            || (self.store.is_none() && self.exp.state(&self.jobs[k]) == JobState::Done)
    }

    /// Record job `k` if it finished here before it had a record, without rerunning it. A
    /// finished run of another config is an error naming its directory. Returns whether it
    /// recorded.
    pub fn import_finished(&mut self, k: usize) -> Result<bool> {
        let (Some(store), None) = (&self.store, &self.recorded[k]) else {
            return Ok(false);
        };
        let job = &self.jobs[k];
        if self.exp.state(job) != JobState::Done {
            return Ok(false);
        }
        let digest = self.exp.done_record(job).and_then(|r| r.config_digest);
        if digest.as_deref() != Some(self.configs[k].digest.as_str()) {
            bail!(
                "{} finished with another config than the plan's job {} (or before configs \
                 were digested): move it away to rerun the job",
                self.exp.run_dir(job).display(),
                job.id
            );
        }
        let record = self.exp.result_of(&self.plan, job, &self.configs[k])?;
        match store.write_new(&record) {
            Ok(_) => {}
            // Another process recorded it first: the record on disk is the one that counts.
            Err(skild_learner::experiment::StoreError::Exists { .. }) => {}
            Err(e) => return Err(e.into()),
        }
        self.recorded[k] = Some(record);
        Ok(true)
    }

    /// A recorded skill job must train again when one of its task jobs still waits and its
    /// checkpoint is not here (a fresh machine); runs are deterministic, so its record stays.
    pub fn must_retrain(&self, k: usize) -> bool {
        self.jobs[k].is_skills()
            && self.is_done(k)
            && self.exp.state(&self.jobs[k]) != JobState::Done
            && (0..self.jobs.len()).any(|t| self.needs(t) == Some(k) && !self.is_done(t))
    }

    /// After job `k` ran: write its record, or, for a retrained skill job, check that it
    /// evaluates as its record says (a warning when not: another CPU kind gives other float
    /// bits). Returns the new record's path.
    pub fn record(&mut self, k: usize) -> Result<Option<PathBuf>> {
        let Some(store) = &self.store else {
            return Ok(None);
        };
        let job = &self.jobs[k];
        let record = self.exp.result_of(&self.plan, job, &self.configs[k])?;
        match &self.recorded[k] {
            Some(kept) => {
                if kept.eval != record.eval {
                    eprintln!(
                        "warning  {}: retrained skills evaluate differently from the record {} \
                         (another CPU kind gives other float bits); its task jobs use the \
                         retrained skills",
                        job.id,
                        store.record_path(&self.plan.name, job).display()
                    );
                }
                Ok(None)
            }
            None => {
                let path = store.write_new(&record)?;
                self.recorded[k] = Some(record);
                Ok(Some(path))
            }
        }
    }
}
