//! An experiment plan (`skild experiment run PLAN.toml`): envs × methods × seeds × tasks with
//! their budgets, expanded into jobs. Each job is one ordinary run directory under the
//! experiment directory; a job's command is what a user would type for that run.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What can be wrong with a plan; every variant names the key.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("cannot read plan {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("plan {path}: {msg}")]
    Parse { path: PathBuf, msg: String },
    #[error("plan key `{key}`: {why}")]
    Invalid { key: String, why: String },
}

/// The whole plan file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// The plan's name: its file stem (the results store's folder of its records).
    #[serde(skip)]
    pub name: String,
    /// One line on what the plan measures (the report's title).
    #[serde(default)]
    pub title: String,
    /// Config files layered under every job (`--config`, in order; relative to the plan file).
    #[serde(default)]
    pub configs: Vec<PathBuf>,
    /// Method ids (`train.method`), every env runs every method.
    pub methods: Vec<String>,
    /// Seeds; every (env, method) runs every seed.
    pub seeds: Vec<u64>,
    /// Task-phase settings: name → extra config files for task jobs (flat methods' jobs too),
    /// so every task figure can be measured under more than one task-PPO setting.
    #[serde(default = "default_task_settings")]
    pub task_settings: BTreeMap<String, Vec<PathBuf>>,
    /// Methods that run only some task settings: method → setting names (default: all).
    #[serde(default)]
    pub method_settings: BTreeMap<String, Vec<String>>,
    /// The envs with their budgets and tasks.
    pub env: Vec<EnvPlan>,
    /// Evaluation of every finished job.
    #[serde(default)]
    pub eval: EvalPlan,
}

fn default_task_settings() -> BTreeMap<String, Vec<PathBuf>> {
    BTreeMap::from([("spec".to_string(), Vec::new())])
}

/// One env of the plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvPlan {
    /// Env id.
    pub id: String,
    /// The folder of this env's jobs (default: the env id); two `[[env]]` tables of one env
    /// (for example ground-truth and learned graphs) need labels of their own.
    #[serde(default)]
    pub label: Option<String>,
    /// The methods of this env (default: the plan's `methods`).
    #[serde(default)]
    pub methods: Option<Vec<String>>,
    /// `learned` or `ground-truth`.
    pub graphs: String,
    /// Reward-free skill steps of each skill method (K_pt).
    pub skill_steps: u64,
    /// Task steps of each task phase (K_ft); a flat method's run gets `skill_steps +
    /// task_steps` (K_pt + K_ft, the equal-budget protocol of baselines.md §4). May be left out
    /// when `tasks` is empty.
    #[serde(default)]
    pub task_steps: u64,
    /// Downstream tasks (may be empty: skills and visitation only).
    #[serde(default)]
    pub tasks: Vec<String>,
    /// Extra config files for this env's jobs (after the plan's `configs`).
    #[serde(default)]
    pub configs: Vec<PathBuf>,
}

impl EnvPlan {
    /// The folder of this env's jobs under `runs/` and in the store.
    pub fn label(&self) -> &str {
        self.label.as_deref().unwrap_or(&self.id)
    }

    /// The methods this env runs.
    pub fn methods<'a>(&'a self, plan: &'a Plan) -> &'a [String] {
        self.methods.as_deref().unwrap_or(&plan.methods)
    }

    /// Env steps of a flat method's run: K_pt + K_ft.
    pub fn flat_steps(&self) -> u64 {
        self.skill_steps + self.task_steps
    }
}

/// Evaluation settings (the same as `skild eval` flags).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalPlan {
    /// `skild eval graphs --episodes` on every skill job.
    pub graph_episodes: usize,
    /// `skild eval task --episodes` on every task job.
    pub task_episodes: usize,
    /// `--seed` of both evaluations.
    pub seed: u64,
}

impl Default for EvalPlan {
    fn default() -> Self {
        EvalPlan {
            graph_episodes: 500,
            task_episodes: 100,
            seed: 7,
        }
    }
}

/// What a job trains.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobKind {
    /// Reward-free skills of a skill method.
    Skills,
    /// A task phase over the skills of job `skills` (an index into the job list), or a flat
    /// method's task run when `skills` is `None`.
    Task {
        task: String,
        setting: String,
        skills: Option<usize>,
    },
}

/// One run of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// `label/method/s<seed>/skills` or `label/method/s<seed>/<task>-<setting>` (the label is
    /// the env id unless the plan gives one): its run directory under `<experiment>/runs/`, its
    /// record under the store's plan folder and its name in logs.
    pub id: String,
    /// The `[[env]]` label the job belongs to.
    pub label: String,
    pub env: String,
    pub method: String,
    pub seed: u64,
    pub graphs: String,
    pub steps: u64,
    pub kind: JobKind,
    /// Config files in layering order (absolute or relative to the working directory).
    pub configs: Vec<PathBuf>,
}

impl Job {
    /// Is this a skill job?
    pub fn is_skills(&self) -> bool {
        self.kind == JobKind::Skills
    }

    /// The task of a task job.
    pub fn task(&self) -> Option<&str> {
        match &self.kind {
            JobKind::Task { task, .. } => Some(task),
            JobKind::Skills => None,
        }
    }
}

impl Plan {
    /// Read and check a plan file; config paths are made relative to the plan's folder.
    pub fn load(path: &Path) -> Result<Plan, PlanError> {
        let text = std::fs::read_to_string(path).map_err(|source| PlanError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut plan = Plan::parse(&text, path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        let rebase = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        plan.configs.iter_mut().for_each(rebase);
        for files in plan.task_settings.values_mut() {
            files.iter_mut().for_each(rebase);
        }
        for env in &mut plan.env {
            env.configs.iter_mut().for_each(rebase);
        }
        Ok(plan)
    }

    /// Parse and check plan text (`path` names it in errors; paths stay as written).
    pub fn parse(text: &str, path: &Path) -> Result<Plan, PlanError> {
        let mut plan: Plan = toml::from_str(text).map_err(|e| PlanError::Parse {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
        plan.name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "plan".into());
        plan.check()?;
        Ok(plan)
    }

    fn check(&self) -> Result<(), PlanError> {
        let invalid = |key: &str, why: String| {
            Err(PlanError::Invalid {
                key: key.to_string(),
                why,
            })
        };
        if self.methods.is_empty() {
            return invalid("methods", "list at least one method".into());
        }
        if self.seeds.is_empty() {
            return invalid("seeds", "list at least one seed".into());
        }
        if self.env.is_empty() {
            return invalid("env", "add at least one [[env]] table".into());
        }
        if self.task_settings.is_empty() {
            return invalid("task_settings", "name at least one setting".into());
        }
        check_methods("methods", &self.methods)?;
        for (method, settings) in &self.method_settings {
            let key = format!("method_settings.{method}");
            if !self.methods.contains(method)
                && !self
                    .env
                    .iter()
                    .any(|e| e.methods.as_ref().is_some_and(|m| m.contains(method)))
            {
                return invalid(&key, format!("{method:?} is not a method of the plan"));
            }
            if settings.is_empty() {
                return invalid(&key, "name at least one task setting".into());
            }
            for s in settings {
                if !self.task_settings.contains_key(s) {
                    return invalid(
                        &key,
                        format!(
                            "{s:?} is not a task setting: {:?}",
                            self.task_settings.keys().collect::<Vec<_>>()
                        ),
                    );
                }
            }
        }
        let mut labels = std::collections::BTreeSet::new();
        for (k, env) in self.env.iter().enumerate() {
            let spec = skild_envs::spec_of(&env.id).map_err(|e| PlanError::Invalid {
                key: format!("env[{k}].id"),
                why: e.to_string(),
            })?;
            if !labels.insert(env.label()) {
                return invalid(
                    &format!("env[{k}].label"),
                    format!(
                        "{:?} is the folder of another [[env]] too: give each a label of its own",
                        env.label()
                    ),
                );
            }
            if env.label().is_empty() || env.label().contains(['/', '\\', '.']) {
                return invalid(
                    &format!("env[{k}].label"),
                    format!("{:?}: a label is one folder name", env.label()),
                );
            }
            if let Some(methods) = &env.methods {
                check_methods(&format!("env[{k}].methods"), methods)?;
            }
            if !matches!(env.graphs.as_str(), "learned" | "ground-truth") {
                return invalid(
                    &format!("env[{k}].graphs"),
                    format!("{:?}: use learned or ground-truth", env.graphs),
                );
            }
            for task in &env.tasks {
                if spec.task_index(task).is_none() {
                    return invalid(
                        &format!("env[{k}].tasks"),
                        format!("{task:?} is not a task of {}: {:?}", env.id, spec.tasks),
                    );
                }
            }
            if env.task_steps == 0 && !env.tasks.is_empty() {
                return invalid(&format!("env[{k}].task_steps"), "must be at least 1".into());
            }
            if env.skill_steps == 0 && env.methods(self).iter().any(|m| !is_flat(m)) {
                return invalid(
                    &format!("env[{k}].skill_steps"),
                    "must be at least 1".into(),
                );
            }
        }
        Ok(())
    }

    /// The task settings `method` runs under.
    pub fn settings_of<'a>(&'a self, method: &str) -> Vec<&'a str> {
        match self.method_settings.get(method) {
            Some(only) => self
                .task_settings
                .keys()
                .filter(|s| only.contains(s))
                .map(String::as_str)
                .collect(),
            None => self.task_settings.keys().map(String::as_str).collect(),
        }
    }

    /// Every job of the plan, skill jobs before the task jobs that use them.
    pub fn jobs(&self) -> Vec<Job> {
        let mut jobs = Vec::new();
        for env in &self.env {
            let mut configs = self.configs.clone();
            configs.extend(env.configs.iter().cloned());
            for method in env.methods(self) {
                for &seed in &self.seeds {
                    let base = format!("{}/{}/s{}", env.label(), method, seed);
                    let skills = if is_flat(method) {
                        None
                    } else {
                        jobs.push(Job {
                            id: format!("{base}/skills"),
                            label: env.label().to_string(),
                            env: env.id.clone(),
                            method: method.clone(),
                            seed,
                            graphs: env.graphs.clone(),
                            steps: env.skill_steps,
                            kind: JobKind::Skills,
                            configs: configs.clone(),
                        });
                        Some(jobs.len() - 1)
                    };
                    let steps = if skills.is_some() {
                        env.task_steps
                    } else {
                        env.flat_steps()
                    };
                    for task in &env.tasks {
                        for setting in self.settings_of(method) {
                            let mut task_configs = configs.clone();
                            task_configs.extend(self.task_settings[setting].iter().cloned());
                            jobs.push(Job {
                                id: format!("{base}/{task}-{setting}"),
                                label: env.label().to_string(),
                                env: env.id.clone(),
                                method: method.clone(),
                                seed,
                                graphs: env.graphs.clone(),
                                steps,
                                kind: JobKind::Task {
                                    task: task.clone(),
                                    setting: setting.to_string(),
                                    skills,
                                },
                                configs: task_configs,
                            });
                        }
                    }
                }
            }
        }
        jobs
    }
}

/// Every name a known method, none twice.
fn check_methods(key: &str, methods: &[String]) -> Result<(), PlanError> {
    let invalid = |key: String, why: String| Err(PlanError::Invalid { key, why });
    if methods.is_empty() {
        return invalid(key.to_string(), "list at least one method".into());
    }
    for (k, m) in methods.iter().enumerate() {
        if let Err(why) = m.parse::<skild_core::config::Method>() {
            return invalid(format!("{key}[{k}]"), why);
        }
    }
    let mut sorted = methods.to_vec();
    sorted.sort();
    sorted.dedup();
    if sorted.len() != methods.len() {
        return invalid(key.to_string(), "a method is listed twice".into());
    }
    Ok(())
}

/// Does `method` learn over primitive actions, so that it has task jobs only (baselines.md §4,
/// §6)? An unknown name is not flat (the plan check refuses it first).
pub fn is_flat(method: &str) -> bool {
    method
        .parse::<skild_core::config::Method>()
        .is_ok_and(|m| m.is_flat())
}

#[cfg(test)]
mod tests {
    use super::*;

    const PLAN: &str = r#"
methods = ["skild", "ppo"]
seeds = [0, 1]
[task_settings]
spec = []
tuned = ["overlays/task-fast.toml"]
[[env]]
id = "cleaning_car"
graphs = "ground-truth"
skill_steps = 1000
task_steps = 2000
tasks = ["clean_car", "soak_rag"]
"#;

    #[test]
    fn a_plan_expands_into_skill_jobs_before_the_task_jobs_that_use_them() {
        let plan = Plan::parse(PLAN, Path::new("p.toml")).unwrap();
        let jobs = plan.jobs();
        // skild: 2 seeds × (1 skill job + 2 tasks × 2 settings); ppo: 2 seeds × 4 task jobs.
        assert_eq!(jobs.len(), 2 * 5 + 2 * 4);
        for (k, job) in jobs.iter().enumerate() {
            if let JobKind::Task { skills, .. } = &job.kind {
                match skills {
                    Some(s) => {
                        assert!(*s < k && jobs[*s].is_skills() && jobs[*s].seed == job.seed);
                        assert_eq!(jobs[*s].method, job.method);
                    }
                    None => assert!(is_flat(&job.method)),
                }
            }
        }
        assert_eq!(jobs[0].id, "cleaning_car/skild/s0/skills");
        assert_eq!(jobs[0].steps, 1000);
        assert_eq!(jobs[1].id, "cleaning_car/skild/s0/clean_car-spec");
        assert_eq!(jobs[2].id, "cleaning_car/skild/s0/clean_car-tuned");
        assert_eq!(
            jobs[2].configs,
            vec![PathBuf::from("overlays/task-fast.toml")]
        );
        assert_eq!(jobs[10].id, "cleaning_car/ppo/s0/clean_car-spec");
    }

    /// The plans the repo ships load, and their config files exist.
    #[test]
    fn shipped_plans_load() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut loaded = 0;
        for dir in ["configs/experiments", "tests/plans"] {
            for entry in std::fs::read_dir(root.join(dir)).unwrap() {
                let path = entry.unwrap().path();
                let plan = Plan::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                for job in plan.jobs() {
                    for file in &job.configs {
                        assert!(file.is_file(), "{}: {}", path.display(), file.display());
                    }
                }
                loaded += 1;
            }
        }
        assert!(loaded >= 3, "only {loaded} plans");
    }

    #[test]
    fn envs_name_their_methods_and_labels_and_methods_their_settings() {
        let text = format!(
            "{PLAN}\n[method_settings]\nppo = [\"tuned\"]\n[[env]]\nid = \"cleaning_car\"\n\
             label = \"cleaning_car-learned\"\ngraphs = \"learned\"\nmethods = [\"skild\"]\n\
             skill_steps = 100\ntask_steps = 200\ntasks = [\"soak_rag\"]\n"
        );
        let plan = Plan::parse(&text, Path::new("dir/my-plan.toml")).unwrap();
        assert_eq!(plan.name, "my-plan");
        let jobs = plan.jobs();
        // env 0: skild 2 × (1 + 2 × 2), ppo tuned only 2 × 2; env 1: skild 2 × (1 + 2).
        assert_eq!(jobs.len(), 10 + 4 + 6);
        let flat: Vec<&Job> = jobs.iter().filter(|j| j.method == "ppo").collect();
        assert!(flat
            .iter()
            .all(|j| j.id.ends_with("-tuned") && j.steps == 1000 + 2000));
        let learned: Vec<&Job> = jobs.iter().filter(|j| j.graphs == "learned").collect();
        assert_eq!(learned.len(), 6);
        assert!(learned
            .iter()
            .all(|j| j.id.starts_with("cleaning_car-learned/skild/")
                && j.label == "cleaning_car-learned"));
        let bad = |from: &str, to: &str| {
            Plan::parse(&text.replace(from, to), Path::new("p.toml"))
                .unwrap_err()
                .to_string()
        };
        assert!(bad("label = \"cleaning_car-learned\"", "").contains("env[1].label"));
        assert!(bad("ppo = [\"tuned\"]", "ppo = [\"fast\"]").contains("method_settings.ppo"));
        assert!(bad("ppo = [\"tuned\"]", "csd = [\"tuned\"]").contains("method_settings.csd"));
        assert!(bad("methods = [\"skild\"]", "methods = [\"sklid\"]").contains("env[1].methods[0]"));
    }

    /// docs/experiments.md shows a shipped plan as it is.
    #[test]
    fn the_docs_plan_is_the_shipped_plan() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let docs = std::fs::read_to_string(root.join("docs/experiments.md")).unwrap();
        let shown = docs
            .split("```toml\n")
            .nth(1)
            .and_then(|t| t.split("```").next())
            .expect("a toml block in docs/experiments.md");
        let shipped =
            std::fs::read_to_string(root.join("configs/experiments/printer-comparison.toml"))
                .unwrap();
        assert_eq!(shown, shipped);
    }

    #[test]
    fn bad_plans_are_named_by_key() {
        let bad = |from: &str, to: &str| {
            Plan::parse(&PLAN.replace(from, to), Path::new("p.toml"))
                .unwrap_err()
                .to_string()
        };
        assert!(bad("\"soak_rag\"", "\"soak\"").contains("env[0].tasks"));
        assert!(bad("cleaning_car", "pong").contains("env[0].id"));
        assert!(bad("ground-truth", "truth").contains("env[0].graphs"));
        assert!(bad("seeds = [0, 1]", "seeds = []").contains("`seeds`"));
        assert!(bad("\"skild\", \"ppo\"", "\"ppo\", \"ppo\"").contains("`methods`"));
        assert!(bad("\"skild\", \"ppo\"", "\"skild\", \"dyan\"").contains("methods[1]"));
        assert!(bad("task_steps = 2000", "task_step = 2000").contains("task_step"));
    }
}
