//! A config built in layers: a base (the defaults, or a run's saved config), TOML files merged
//! over it key by key in order, then single-key `--set` overrides. Each layer is type-checked
//! as it is applied, so an unknown key or a bad value is reported with the layer it came from.
//!
//! A method's own section (`[csd]`, `[coins]`, `[elden]`, `[dusdi]`) may be changed by a file
//! that names no method (a shared overlay such as the tests' tiny config, which sizes every
//! method) but not by a file that names another method nor by a `--set` under another method:
//! such a key would silently do nothing. [`LayeredConfig::build_for`] checks it; a resolved
//! config (every section present, as a run stores it) carries every method's section by
//! construction and is exempt, and so are the configs runs read back ([`LayeredConfig::build`]).

use super::{ConfigError, Method, SkildConfig};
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
    /// The defaults, to tell a changed key of a method's section from a restated one.
    defaults: toml::Table,
    /// Keys of a method's own section changed by a layer that names a method, or by `--set`.
    method_keys: Vec<MethodKey>,
}

/// A changed key of one method's own section, and the layer that changed it.
#[derive(Debug, Clone)]
struct MethodKey {
    layer: String,
    key: String,
    owner: Method,
}

impl LayeredConfig {
    /// Start from `base` (every key present, so later layers change only what they name).
    pub fn over(base: &SkildConfig) -> Self {
        LayeredConfig {
            doc: base.to_value(),
            defaults: SkildConfig::default().to_value(),
            method_keys: Vec::new(),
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
        let names_method = table
            .get("train")
            .and_then(toml::Value::as_table)
            .is_some_and(|t| t.contains_key("method"));
        let resolved = self
            .defaults
            .keys()
            .all(|section| table.contains_key(section));
        let changed = if names_method && !resolved {
            self.changed_method_keys(&table, label)
        } else {
            Vec::new()
        };
        let mut next = self.doc.clone();
        merge(&mut next, table);
        typed(&next, label, None)?;
        self.doc = next;
        self.method_keys.extend(changed);
        Ok(self)
    }

    /// The keys of methods' own sections in `table` whose values differ from the defaults.
    fn changed_method_keys(&self, table: &toml::Table, layer: &str) -> Vec<MethodKey> {
        let mut changed = Vec::new();
        for (section, value) in table {
            let (Some(owner), Some(keys)) = (section_owner(section), value.as_table()) else {
                continue;
            };
            for (key, value) in keys {
                if self.default_of(section, key) != Some(value) {
                    changed.push(MethodKey {
                        layer: layer.to_string(),
                        key: format!("{section}.{key}"),
                        owner,
                    });
                }
            }
        }
        changed
    }

    fn default_of(&self, section: &str, key: &str) -> Option<&toml::Value> {
        self.defaults.get(section)?.as_table()?.get(key)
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
        if let [section, key] = parts.as_slice() {
            if let Some(owner) = section_owner(section) {
                if self.default_of(section, key) != Some(&o.value) {
                    self.method_keys.push(MethodKey {
                        layer: label,
                        key: format!("{section}.{key}"),
                        owner,
                    });
                }
            }
        }
        Ok(self)
    }

    /// The config of all layers, validated (a saved config read back: no method-section check).
    pub fn build(&self) -> Result<SkildConfig, ConfigError> {
        let cfg = typed(&self.doc, "layers", None)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config of a command's layers for a run of `method` when a flag sets it after them
    /// (`--method`), else of the layers' own `train.method`, validated: a key of another
    /// method's section that a layer changed is an error naming the key, both methods and the
    /// layer.
    pub fn build_for(&self, method: Option<Method>) -> Result<SkildConfig, ConfigError> {
        let cfg = typed(&self.doc, "layers", None)?;
        let method = method.unwrap_or(cfg.train.method);
        if let Some(k) = self.method_keys.iter().find(|k| k.owner != method) {
            return Err(ConfigError::Key {
                layer: k.layer.clone(),
                key: k.key.clone(),
                msg: format!(
                    "belongs to method {}'s own section, but train.method is {}: only {} reads it",
                    k.owner.name(),
                    method.name(),
                    k.owner.name()
                ),
            });
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// The method whose own section `section` is, if it is one.
fn section_owner(section: &str) -> Option<Method> {
    Method::ALL
        .into_iter()
        .find(|m| m.spec().config_section() == Some(section))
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
    fn a_method_section_goes_only_to_its_method() {
        let layers = |text: &str, sets: &[&str]| {
            let mut l = LayeredConfig::over(&SkildConfig::default());
            l.text(text, "a.toml").unwrap();
            for s in sets {
                l.set(&set(s)).unwrap();
            }
            l
        };
        // A file naming another method.
        let foreign = layers("[train]\nmethod = \"diayn\"\n[csd]\nhidden = 32\n", &[]);
        // Read back as a saved config, it is taken as is.
        assert_eq!(foreign.build().unwrap().csd.hidden, 32);
        let err = foreign.build_for(None).unwrap_err().to_string();
        for word in ["a.toml", "csd.hidden", "csd", "diayn"] {
            assert!(err.contains(word), "{word}: {err}");
        }
        // A `--set` under another method, the method from a flag.
        let l = layers("", &["coins.success_window=5"]);
        let err = l.build_for(Some(Method::Csd)).unwrap_err().to_string();
        for word in ["--set coins.success_window=5", "coins", "csd"] {
            assert!(err.contains(word), "{word}: {err}");
        }
        assert_eq!(
            l.build_for(Some(Method::Coins))
                .unwrap()
                .coins
                .success_window,
            5
        );
        // A shared overlay (no method named) sizes every method; restating a default is no change.
        let shared = layers("[csd]\nhidden = 32\n", &["train.method=diayn"]);
        assert_eq!(shared.build_for(None).unwrap().csd.hidden, 32);
        let default_hidden = SkildConfig::default().csd.hidden;
        let restated = format!("[train]\nmethod = \"skild\"\n[csd]\nhidden = {default_hidden}\n");
        assert!(layers(&restated, &[]).build_for(None).is_ok());
        // A resolved config (a run's config.toml) names its method and holds every section.
        let mut run = SkildConfig::default();
        run.csd.hidden = 32;
        assert_eq!(layers(&run.to_toml(), &[]).build_for(None).unwrap(), run);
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
