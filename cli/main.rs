//! `skild`: the one user-facing command. Thin: parses flags, sets up logging, and calls into the
//! library crates (envs, core, actor, learner, model-server), which hold all the logic.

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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_new(&cli.log).unwrap_or_else(|e| {
        eprintln!("error: --log {:?}: {e}", cli.log);
        std::process::exit(2)
    });
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let result = match cli.command {
        Command::Env(cmd) => env_cmd::run(cmd),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
