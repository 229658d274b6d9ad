//! `skild`: the one user-facing command. Thin: parses flags, sets up logging, and calls into the
//! library crates (envs, core, actor, learner, model-server), which hold all the logic.

mod dynamics_cmd;
mod env_cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// SkiLD (Skill Discovery via Local Dependencies) training service.
#[derive(Parser)]
#[command(name = "skild", version, about, propagate_version = true)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), e.g. `info`, `skild_learner=debug`.
    #[arg(long, global = true, default_value = "info", env = "SKILD_LOG")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Factored environments: list, replay reference traces, render, benchmark.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// The learned dynamics model alone: warm-up training on random play, graph evaluation.
    #[command(subcommand)]
    Dynamics(dynamics_cmd::DynamicsCommand),
    /// Print the full resolved configuration (defaults, or a TOML file merged over them).
    Config {
        #[command(subcommand)]
        cmd: ConfigCommand,
    },
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Print every hyperparameter with its value.
    Show {
        /// TOML file to load over the defaults (unknown keys and bad values are errors).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_new(&cli.log).unwrap_or_else(|e| {
        eprintln!("error: --log {:?}: {e}", cli.log);
        std::process::exit(2)
    });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Dynamics(cmd) => dynamics_cmd::run(cmd),
        Command::Config {
            cmd: ConfigCommand::Show { config },
        } => config_show(config),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn config_show(path: Option<std::path::PathBuf>) -> anyhow::Result<ExitCode> {
    let cfg = match path {
        Some(p) => skild_core::config::SkildConfig::load(&p)?,
        None => skild_core::config::SkildConfig::default(),
    };
    print!("{}", cfg.to_toml());
    Ok(ExitCode::SUCCESS)
}
