//! `--config FILE`... and `--set KEY=VALUE`...: the config flags of every command that reads a
//! run config, in one clap struct.

use anyhow::Result;
use clap::Args;
use skild_core::config::{KeyOverride, Method, SkildConfig};
use std::path::PathBuf;

/// Config files and single-key overrides, applied over a base config in that order.
#[derive(Args, Clone, Debug, Default)]
pub struct ConfigArgs {
    /// TOML config merged key by key over the defaults; repeat it to layer files, later ones
    /// override earlier ones (unknown keys and bad values are errors naming the file and key).
    #[arg(long = "config", value_name = "FILE")]
    pub files: Vec<PathBuf>,
    /// One key over all --config files, e.g. `--set lower.hidden=[64,64]` or
    /// `--set env.id=thawing` (the value is TOML; a bare word is a string); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = parse_override)]
    pub sets: Vec<KeyOverride>,
}

fn parse_override(arg: &str) -> Result<KeyOverride, String> {
    arg.parse()
        .map_err(|e: skild_core::config::ConfigError| e.to_string())
}

impl ConfigArgs {
    /// Whether neither --config nor --set was given.
    pub fn is_empty(&self) -> bool {
        self.files.is_empty() && self.sets.is_empty()
    }

    /// The files, then the overrides, over `base`, validated.
    pub fn resolve(&self, base: &SkildConfig) -> Result<SkildConfig> {
        self.resolve_for(base, None)
    }

    /// As [`ConfigArgs::resolve`] for a run of `method` (a `--method` flag): a file naming
    /// another method, or a `--set`, may not change `method`'s own section.
    pub fn resolve_for(&self, base: &SkildConfig, method: Option<Method>) -> Result<SkildConfig> {
        Ok(SkildConfig::layered_for(
            base,
            &self.files,
            &self.sets,
            method,
        )?)
    }
}
