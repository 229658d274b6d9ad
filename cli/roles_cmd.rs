//! The service roles as processes: `skild learner`, `skild actor`, and `skild launch --local`,
//! which starts a model server, a learner and N actors as child processes on this host, shows
//! the learner's progress, and stops them all on Ctrl-C or when the learner is done.

use crate::tls_args::TlsArgs;
use crate::train_cmd::{only_steps_changed, RunConfigArgs};
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use skild_actor::identity::{ActorIdentity, IdentityError};
use skild_actor::service::{
    run_actor_service, ActorServiceError, ActorServiceOptions, ActorTransport,
};
use skild_core::config::SkildConfig;
use skild_learner::round::RunOptions;
use skild_learner::run_dir::ShutdownSignal;
use skild_learner::service::{run_learner_service, LearnerServiceOptions};
use skild_transport::grpc::ClientError;
use std::net::{SocketAddr, TcpListener};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Flags of `skild learner`.
#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    run: RunConfigArgs,
    /// Run directory.
    #[arg(long)]
    run_dir: PathBuf,
    /// Continue the run from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Continue the run in --run-dir if it holds one, else start it there (for containers that
    /// are restarted with the same command).
    #[arg(long, conflicts_with = "resume")]
    resume_if_exists: bool,
    /// On resume, accept a config that differs from the run's (logged in run.json).
    #[arg(long)]
    allow_config_change: bool,
    /// gRPC transition ingest address.
    #[arg(long, default_value = "0.0.0.0:50051")]
    ingest_addr: SocketAddr,
    /// Stats / health / reflection address: loopback unless told otherwise (e.g.
    /// `0.0.0.0:50052` to answer `skild stats` from other hosts, best with the TLS flags).
    #[arg(long, default_value = "127.0.0.1:50052")]
    stats_addr: SocketAddr,
    /// Prometheus /metrics address (plain HTTP; none when absent).
    #[arg(long)]
    metrics_addr: Option<SocketAddr>,
    /// iceoryx2 run name for actors on this host (omit for gRPC only).
    #[arg(long)]
    iceoryx_run: Option<String>,
    /// Model server address.
    #[arg(long, default_value = "127.0.0.1:50061")]
    model_server: String,
    /// Env streams expected: actors × envs per actor.
    #[arg(long, default_value_t = 64)]
    streams: usize,
    #[command(flatten)]
    tls: TlsArgs,
}

/// `skild learner`.
pub fn learner(a: LearnerArgs) -> Result<ExitCode> {
    let cfg = a.run.resolve(&SkildConfig::default())?;
    let stop = ShutdownSignal::install()?;
    let resume = a.resume
        || (a.resume_if_exists
            && a.run_dir
                .join(skild_learner::run_dir::RUN_CONFIG_FILE)
                .is_file());
    // --steps may grow on resume without counting as a config change.
    let allow_config_change =
        a.allow_config_change || (resume && only_steps_changed(&a.run_dir, &cfg));
    let s = run_learner_service(
        &cfg,
        &LearnerServiceOptions {
            run: RunOptions {
                run_dir: a.run_dir,
                resume,
                allow_config_change,
                command_line: std::env::args().collect(),
            },
            ingest_addr: a.ingest_addr,
            stats_addr: a.stats_addr,
            metrics_addr: a.metrics_addr,
            shm_run: a.iceoryx_run,
            model_server: a.model_server,
            max_streams: a.streams,
            tls: a.tls.load()?,
        },
        &stop,
    )?;
    println!(
        "learner {} at {} env steps: {} gradient steps, weights v{}, transitions per actor {:?}",
        if s.interrupted { "stopped" } else { "finished" },
        s.env_steps,
        s.gradient_steps,
        s.weights_version,
        s.transitions_per_actor
    );
    Ok(ExitCode::SUCCESS)
}

/// `--transport`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum TransportFlag {
    /// iceoryx2 shared memory (same host as the learner).
    Iceoryx,
    /// gRPC (any host).
    Grpc,
}

/// `--id`: a number, or `auto` (leased from the learner at connect time).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdFlag {
    /// Distinct per actor of a run.
    Fixed(u32),
    /// Leased from the learner's registry on its ingest address (`--learner`).
    Auto,
}

fn parse_id(s: &str) -> Result<IdFlag, String> {
    match s {
        "auto" => Ok(IdFlag::Auto),
        n => n
            .parse()
            .map(IdFlag::Fixed)
            .map_err(|e| format!("{n:?} is neither `auto` nor an actor id: {e}")),
    }
}

/// Flags of `skild actor`. Every role flag can also come from the environment variable named
/// in its help (containers: one image, settings by environment).
#[derive(Args)]
pub struct ActorArgs {
    #[command(flatten)]
    run: RunConfigArgs,
    /// Actor id (distinct per actor of a run), or `auto`: leased from the learner at connect
    /// time, so the replicas of a scaled service need no flag of their own.
    #[arg(long, env = "SKILD_ACTOR_ID", value_parser = parse_id)]
    id: IdFlag,
    /// With `--id auto`: where the leased id is kept for this actor's next process (a container
    /// restarted in place gets its id back at once).
    #[arg(long, env = "SKILD_ACTOR_ID_FILE")]
    id_file: Option<PathBuf>,
    /// How to ship transitions.
    #[arg(long, value_enum, default_value = "grpc", env = "SKILD_TRANSPORT")]
    transport: TransportFlag,
    /// Learner gRPC ingest address (transitions with --transport grpc; the id registry with
    /// --id auto).
    #[arg(long, default_value = "127.0.0.1:50051", env = "SKILD_LEARNER")]
    learner: String,
    /// iceoryx2 run name (with --transport iceoryx).
    #[arg(long, default_value = "skild", env = "SKILD_ICEORYX_RUN")]
    iceoryx_run: String,
    /// Model server address.
    #[arg(long, default_value = "127.0.0.1:50061", env = "SKILD_MODEL_SERVER")]
    model_server: String,
    #[command(flatten)]
    tls: TlsArgs,
    /// Serve gRPC health (SERVING while the actor runs) on this address, for container health
    /// checks (`skild health --addr …`).
    #[arg(long, env = "SKILD_HEALTH_ADDR")]
    health_addr: Option<SocketAddr>,
}

/// `skild actor`.
pub fn actor(a: ActorArgs) -> Result<ExitCode> {
    let cfg = a.run.resolve(&SkildConfig::default())?;
    let stop = ShutdownSignal::install()?;
    let flag = Arc::new(AtomicBool::new(false));
    {
        let (stop, flag) = (stop.clone(), flag.clone());
        std::thread::spawn(move || loop {
            if stop.is_requested() {
                flag.store(true, std::sync::atomic::Ordering::Relaxed);
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        });
    }
    let identity = match a.id {
        IdFlag::Fixed(id) => ActorIdentity::Fixed(id),
        IdFlag::Auto => ActorIdentity::Leased {
            registry: a.learner.clone(),
            id_file: a.id_file,
        },
    };
    let transport = match a.transport {
        TransportFlag::Grpc => ActorTransport::Grpc(a.learner),
        TransportFlag::Iceoryx => ActorTransport::Iceoryx(a.iceoryx_run),
    };
    let tls = a.tls.load()?;
    // With TLS every listener of the role is TLS, its health check included.
    let _health = a
        .health_addr
        .map(|addr| health_server(addr, tls.clone()))
        .transpose()?;
    let s = match run_actor_service(
        &cfg,
        &ActorServiceOptions {
            identity,
            transport,
            model_server: a.model_server,
            run_seed: cfg.train.seed,
            tls,
        },
        &flag,
    ) {
        Ok(s) => s,
        // No learner answered for the whole join budget: it finished its run (or is gone for
        // good). A clean exit, so a restart policy of `on-failure` leaves the actor down.
        Err(ActorServiceError::Identity(
            e @ IdentityError::Join {
                error: ClientError::Unreachable { .. },
                ..
            },
        )) => {
            eprintln!("actor: {e}; stopping");
            return Ok(ExitCode::SUCCESS);
        }
        Err(e) => return Err(e.into()),
    };
    println!(
        "actor {}: {} env steps shipped; weight versions loaded {:?}",
        s.actor_id, s.env_steps, s.versions_loaded
    );
    Ok(ExitCode::SUCCESS)
}

/// The standard server (gRPC health, reflection) on `addr`, on a runtime of its own, for as
/// long as the returned runtime lives.
fn health_server(
    addr: SocketAddr,
    tls: Option<skild_transport::grpc::Tls>,
) -> Result<tokio::runtime::Runtime> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("actor-health")
        .enable_all()
        .build()?;
    let server = runtime
        .block_on(skild_transport::grpc::serve(
            &skild_transport::grpc::ServeConfig {
                tls,
                ..skild_transport::grpc::ServeConfig::new(addr, None)
            },
            skild_transport::grpc::ServiceSet::new(),
            skild_transport::grpc::StatsHub::new(),
            skild_transport::grpc::Shutdown::new(),
        ))
        .with_context(|| format!("actor health server on {addr}"))?;
    runtime.spawn(server.stopped());
    Ok(runtime)
}

/// Flags of `skild launch`.
#[derive(Args)]
pub struct LaunchArgs {
    /// Start every role on this host (iceoryx2 between actors and learner).
    #[arg(long)]
    local: bool,
    #[command(flatten)]
    run: RunConfigArgs,
    /// Actor processes.
    #[arg(long, default_value_t = 2)]
    actors: u32,
    /// How many of the actors ship over gRPC instead of iceoryx2 (mixed-transport runs).
    #[arg(long, default_value_t = 0)]
    grpc_actors: u32,
    /// Run directory (default /tmp/skild-runs/<env>-launch-s<seed>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Continue the run in --run-dir: the learner resumes from its latest checkpoint and
    /// ingest log, the actors start new streams.
    #[arg(long)]
    resume: bool,
    /// Restarts allowed per actor that dies (the replay ends its cut skills).
    #[arg(long, default_value_t = 3)]
    actor_restarts: u32,
    /// Restarts allowed for the learner (with `--resume`: its checkpoint plus ingest log) and
    /// for the model server, each; one more death ends the launch.
    #[arg(long, default_value_t = 3)]
    role_restarts: u32,
}

fn free_addr() -> Result<SocketAddr> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?)
}

struct Role {
    name: String,
    args: Vec<String>,
    child: Child,
    restarts: u32,
}

/// Start `skild <args>` as role `name`, its output appended to `<logs>/<name>.log`.
fn spawn(name: &str, args: &[String], logs: &std::path::Path) -> Result<Role> {
    Ok(Role {
        name: name.to_string(),
        args: args.to_vec(),
        child: start_child(name, args, logs)?,
        restarts: 0,
    })
}

fn start_child(name: &str, args: &[String], logs: &std::path::Path) -> Result<Child> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(logs.join(format!("{name}.log")))?;
    let mut cmd = Command::new(std::env::current_exe()?);
    cmd.args(args)
        .stdout(log.try_clone()?)
        .stderr(log)
        .stdin(Stdio::null());
    // If launch itself dies (a second Ctrl-C, SIGKILL), each role gets SIGTERM and stops
    // cleanly (the learner checkpoints) instead of running on as an orphan.
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) == -1 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd.spawn().with_context(|| format!("starting {name}"))?;
    println!("{name} pid {}", child.id());
    Ok(child)
}

fn terminate(role: &mut Role) {
    if let Ok(None) = role.child.try_wait() {
        // SIGTERM lets the role checkpoint / flush; SIGKILL after a grace period.
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(role.child.id().to_string())
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = role.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = role.child.kill();
        let _ = role.child.wait();
        tracing::warn!(role = %role.name, "did not stop after SIGTERM; killed");
    }
}

/// `skild launch --local`.
pub fn launch(a: LaunchArgs) -> Result<ExitCode> {
    if !a.local {
        bail!("only `skild launch --local` (all roles on this host) is implemented; use deploy/compose for containers");
    }
    if a.actors == 0 || a.grpc_actors > a.actors {
        bail!("--actors must be ≥ 1 and --grpc-actors ≤ --actors");
    }
    let cfg = a.run.resolve(&SkildConfig::default())?;
    let run_dir = a.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "/tmp/skild-runs/{}-launch-s{}",
            cfg.env.id, cfg.train.seed
        ))
    });
    let pid = std::process::id();
    let scratch = std::env::temp_dir().join(format!("skild-launch-{pid}"));
    std::fs::create_dir_all(&scratch)?;
    let config_path = scratch.join("config.toml");
    std::fs::write(&config_path, cfg.to_toml())?;
    let (model, ingest, stats, metrics) = (free_addr()?, free_addr()?, free_addr()?, free_addr()?);
    let shm_run = format!("launch-{pid}");
    let common = vec!["--config".to_string(), config_path.display().to_string()];
    let stop = ShutdownSignal::install()?;
    let mut roles = vec![spawn(
        "model-server",
        &["model-server".into(), "--addr".into(), model.to_string()],
        &scratch,
    )?];
    let mut learner_args = vec![
        "learner".to_string(),
        "--run-dir".into(),
        run_dir.display().to_string(),
        "--ingest-addr".into(),
        ingest.to_string(),
        "--stats-addr".into(),
        stats.to_string(),
        "--metrics-addr".into(),
        metrics.to_string(),
        "--iceoryx-run".into(),
        shm_run.clone(),
        "--model-server".into(),
        model.to_string(),
        "--streams".into(),
        (a.actors as usize * cfg.env.num_envs).to_string(),
    ];
    if a.resume {
        learner_args.push("--resume".into());
    }
    learner_args.extend(common.clone());
    roles.push(spawn("learner", &learner_args, &scratch)?);
    for id in 0..a.actors {
        let grpc = id >= a.actors - a.grpc_actors;
        let mut args = vec![
            "actor".to_string(),
            "--id".into(),
            id.to_string(),
            "--model-server".into(),
            model.to_string(),
        ];
        if grpc {
            args.extend([
                "--transport".into(),
                "grpc".into(),
                "--learner".into(),
                ingest.to_string(),
            ]);
        } else {
            args.extend([
                "--transport".into(),
                "iceoryx".into(),
                "--iceoryx-run".into(),
                shm_run.clone(),
            ]);
        }
        args.extend(common.clone());
        roles.push(spawn(&format!("actor-{id}"), &args, &scratch)?);
    }
    println!("model server {model}");
    println!("learner stats {stats} (gRPC: skild stats --addr {stats}), metrics http://{metrics}/metrics");
    println!(
        "logs in {}, run dir {}",
        scratch.display(),
        run_dir.display()
    );
    // Follow the learner's stats until it exits.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let bar = indicatif::ProgressBar::new(cfg.train.env_steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} env steps | {msg}")
            .expect("valid template"),
    );
    let mut client = None;
    let (learner_index, first_actor) = (1, 2);
    let code = loop {
        if stop.is_requested() {
            break 130;
        }
        // A learner that exits cleanly has trained its budget (or was stopped): the launch ends.
        let learner_exit = roles[learner_index].child.try_wait();
        if let Ok(Some(status)) = learner_exit {
            if status.success() {
                break 0;
            }
        }
        // Any other exit of the learner or the model server, and a failed actor, is a death.
        let failed = (0..roles.len()).find_map(|i| match roles[i].child.try_wait() {
            Ok(Some(s)) if i < first_actor || !s.success() => Some((i, s)),
            _ => None,
        });
        if let Some((i, status)) = failed {
            let limit = if i < first_actor {
                a.role_restarts
            } else {
                a.actor_restarts
            };
            let role = &mut roles[i];
            let log = format!("{}/{}.log", scratch.display(), role.name);
            if role.restarts >= limit {
                eprintln!(
                    "{} failed ({status}) after {} restarts; see {log}",
                    role.name, role.restarts
                );
                break status.code().filter(|&c| c != 0).unwrap_or(1);
            }
            role.restarts += 1;
            let mut args = role.args.clone();
            let how = if i == learner_index {
                // Its checkpoint plus its ingest log hold every acknowledged transition; the
                // actors reconnect and resend the rest.
                args.push("--resume-if-exists".to_string());
                "with --resume"
            } else if i < first_actor {
                // Same address; it starts empty and the learner sends it the newest weights.
                "on the same address"
            } else {
                // A new seed, so the restarted actor does not replay the episodes it began with.
                let seed = cfg.train.seed.wrapping_add(7919 * u64::from(role.restarts));
                args.extend(["--seed".to_string(), seed.to_string()]);
                "with a new seed"
            };
            let note = format!(
                "{} died ({status}); restarting it {how} ({}/{limit})",
                role.name, role.restarts
            );
            eprintln!("{note}, see {log}");
            tracing::warn!(role = %role.name, restarts = role.restarts, limit, "{note}");
            // The role's own log says it too, between the two runs' lines.
            if let Ok(mut f) = std::fs::OpenOptions::new().append(true).open(&log) {
                use std::io::Write as _;
                let _ = writeln!(f, "== skild launch: {note}");
            }
            role.child = start_child(&role.name, &args, &scratch)?;
        }
        if client.is_none() {
            client = runtime
                .block_on(skild_transport::grpc::StatsClient::connect(
                    &stats.to_string(),
                    Duration::from_millis(500),
                ))
                .ok();
        }
        if let Some(c) = client.as_mut() {
            if let Ok(s) = runtime.block_on(c.get()) {
                bar.set_position(s.env_steps.min(cfg.train.env_steps));
                bar.set_message(format!(
                    "{} actors | updates {} | weights v{} | graphs {}",
                    s.actors_connected,
                    s.updates.values().sum::<u64>(),
                    s.weight_version,
                    s.graph_coverage
                ));
            }
        }
        std::thread::sleep(Duration::from_millis(300));
    };
    bar.finish();
    // Actors first (the learner is gone or going), then the learner, then the model server.
    for i in (0..roles.len()).rev() {
        terminate(&mut roles[i]);
    }
    if code == 0 {
        let summary =
            std::fs::read_to_string(run_dir.join("learner_summary.json")).unwrap_or_default();
        println!("learner summary: {summary}");
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("stopped (code {code}); logs in {}", scratch.display());
        Ok(ExitCode::from(code.clamp(1, 255) as u8))
    }
}
