//! A config built in layers: a base (the defaults, or a run's saved config), TOML files merged
//! over it key by key in order, then single-key `--set` overrides. Each layer is type-checked
//! as it is applied, so an unknown key or a bad value is reported with the layer it came from.

use super::{ConfigError, SkildConfig};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// One `--set KEY=VALUE` override: a dotted key path (`lower.hidden`) and a TOML value.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyOverride {
    /// Dotted key path, e.g. `train.seed`.
    pub key: String,
    /// The value, parsed as TOML (`[64, 64]`, `7`, `"thawing"`); a bare word is a string.
    pub value: toml::Value,
}

impl FromStr for KeyOverride {
    type Err = ConfigError;

    fn from_str(arg: &str) -> Result<Self, ConfigError> {
        let syntax = |why| ConfigError::SetSyntax {
            arg: arg.to_string(),
            why,
        };
        let (key, raw) = arg
            .split_once('=')
            .ok_or_else(|| syntax("expected KEY=VALUE, e.g. train.seed=7"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|part| part.trim().is_empty()) {
            return Err(syntax("the key is a dotted path such as lower.hidden"));
        }
        Ok(KeyOverride {
            key: key.to_string(),
            value: parse_value(raw.trim()),
        })
    }
}

impl fmt::Display for KeyOverride {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}={}", self.key, self.value)
    }
}

/// `raw` as a TOML value, or as a string when it is not one (`thawing`, or an empty value).
fn parse_value(raw: &str) -> toml::Value {
    match format!("value = {raw}").parse::<toml::Table>() {
        Ok(mut table) if table.len() == 1 => table.remove("value").expect("the one key"),
        _ => toml::Value::String(raw.to_string()),
    }
}

/// A config being built layer by layer; `build` validates the result.
#[derive(Debug, Clone)]
pub struct LayeredConfig {
    doc: toml::Table,
}

impl LayeredConfig {
    /// Start from `base` (every key present, so later layers change only what they name).
    pub fn over(base: &SkildConfig) -> Self {
        LayeredConfig {
            doc: base.to_value(),
        }
    }

    /// Merge a TOML file over the layers so far.
    pub fn file(&mut self, path: &Path) -> Result<&mut Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        self.text(&text, &path.display().to_string())
    }

    /// Merge TOML text over the layers so far; `label` names it in errors.
    pub fn text(&mut self, text: &str, label: &str) -> Result<&mut Self, ConfigError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                path: label.to_string(),
                msg: e.to_string(),
            })?;
        let mut next = self.doc.clone();
        merge(&mut next, table);
        typed(&next, label, None)?;
        self.doc = next;
        Ok(self)
    }

    /// Set one key over the layers so far.
    pub fn set(&mut self, o: &KeyOverride) -> Result<&mut Self, ConfigError> {
        let label = format!("--set {o}");
        let mut next = self.doc.clone();
        let parts: Vec<&str> = o.key.split('.').map(str::trim).collect();
        let (last, tables) = parts.split_last().expect("a key has at least one part");
        let mut table = &mut next;
        for (depth, part) in tables.iter().enumerate() {
            let entry = table
                .entry(part.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            table = match entry {
                toml::Value::Table(t) => t,
                _ => {
                    return Err(ConfigError::Key {
                        layer: label,
                        key: parts[..=depth].join("."),
                        msg: "is a value, not a table of keys".into(),
                    })
                }
            };
        }
        table.insert(last.to_string(), o.value.clone());
        typed(&next, &label, Some(&o.key))?;
        self.doc = next;
        Ok(self)
    }

    /// The config of all layers, validated.
    pub fn build(&self) -> Result<SkildConfig, ConfigError> {
        let cfg = typed(&self.doc, "layers", None)?;
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Merge `over` into `base` key by key: tables merge, any other value replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// The typed config of `doc`; an error names `layer` and the key path (`key` when the layer
/// set one key, else the path serde reports).
fn typed(doc: &toml::Table, layer: &str, key: Option<&str>) -> Result<SkildConfig, ConfigError> {
    serde_path_to_error::deserialize(toml::Value::Table(doc.clone())).map_err(
        |e: serde_path_to_error::Error<toml::de::Error>| ConfigError::Key {
            layer: layer.to_string(),
            key: key.map_or_else(|| e.path().to_string(), str::to_string),
            msg: e.inner().message().to_string(),
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(arg: &str) -> KeyOverride {
        arg.parse().unwrap()
    }

    #[test]
    fn set_values_parse_as_toml_and_bare_words_as_strings() {
        assert_eq!(set("train.seed=7").value, toml::Value::Integer(7));
        assert_eq!(
            set("lower.hidden=[64,64]").value,
            toml::Value::Array(vec![64.into(), 64.into()])
        );
        assert_eq!(set("env.id=thawing").value, toml::Value::from("thawing"));
        assert_eq!(
            set("env.id=\"thawing\"").value,
            toml::Value::from("thawing")
        );
        assert_eq!(set("env.task=").value, toml::Value::from(""));
        assert_eq!(set(" lower.lr = 1e-3 ").key, "lower.lr");
        for bad in ["train.seed", "=7", "train..seed=7", ".seed=7"] {
            let err = bad.parse::<KeyOverride>().unwrap_err().to_string();
            assert!(err.contains(bad), "{bad}: {err}");
        }
    }

    #[test]
    fn layers_merge_key_by_key_in_order() {
        let cfg = LayeredConfig::over(&SkildConfig::default())
            .text("[lower]\nhidden = [128, 128]\nlr = 0.001\n", "a.toml")
            .unwrap()
            .text("[lower]\nlr = 0.002\n[train]\nseed = 5\n", "b.toml")
            .unwrap()
            .set(&set("train.seed=7"))
            .unwrap()
            .set(&set("lower.hidden=[64, 32]"))
            .unwrap()
            .build()
            .unwrap();
        let mut want = SkildConfig::default();
        want.lower.hidden = vec![64, 32];
        want.lower.lr = 0.002;
        want.train.seed = 7;
        assert_eq!(cfg, want);
    }

    #[test]
    fn a_base_other_than_the_defaults_keeps_what_no_layer_names() {
        let mut base = SkildConfig::default();
        base.train.env_steps = 1234;
        base.env.id = "thawing".into();
        let cfg = LayeredConfig::over(&base)
            .set(&set("train.seed=2"))
            .unwrap()
            .build()
            .unwrap();
        assert_eq!(
            (cfg.train.env_steps, cfg.env.id.as_str(), cfg.train.seed),
            (1234, "thawing", 2)
        );
    }

    #[test]
    fn errors_name_the_layer_and_the_key() {
        let base = SkildConfig::default();
        let err = LayeredConfig::over(&base)
            .text("[lower]\ngama = 0.9\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("x.toml") && err.contains("gama"), "{err}");
        let err = LayeredConfig::over(&base)
            .text("[lower]\nhidden = \"wide\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("x.toml") && err.contains("lower.hidden"),
            "{err}"
        );
        let err = LayeredConfig::over(&base)
            .set(&set("train.sed=7"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("train.sed") && err.contains("unknown field"),
            "{err}"
        );
        let err = LayeredConfig::over(&base)
            .set(&set("trian.seed=7"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("trian.seed"), "{err}");
        let err = LayeredConfig::over(&base)
            .set(&set("train.seed=seven"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("train.seed") && err.contains("seven"), "{err}");
        let err = LayeredConfig::over(&base)
            .set(&set("train.seed.low=1"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`train.seed`") && err.contains("not a table"),
            "{err}"
        );
        // Range checks run on the result of all layers and name the key.
        let err = LayeredConfig::over(&base)
            .set(&set("lower.gamma=1.5"))
            .unwrap()
            .build()
            .unwrap_err()
            .to_string();
        assert!(err.contains("lower.gamma"), "{err}");
    }

    #[test]
    fn a_failed_layer_leaves_the_config_as_it_was() {
        let mut layers = LayeredConfig::over(&SkildConfig::default());
        layers.set(&set("train.seed=3")).unwrap();
        assert!(layers.set(&set("train.seed=[1]")).is_err());
        assert_eq!(layers.build().unwrap().train.seed, 3);
    }
}
