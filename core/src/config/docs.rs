//! Every config key with its doc comment, read from the fields themselves
//! (`#[derive(ConfigDocs)]`), and the resolved config printed with those docs beside the values.

use super::SkildConfig;

/// One key of a config table and the doc comment of its field.
#[derive(Debug, Clone, Copy)]
pub struct KeyDoc {
    /// The key as written in TOML (the field name).
    pub name: &'static str,
    /// The field's doc comment as one paragraph.
    pub doc: &'static str,
    /// The keys under it when the field is itself a table (a `[section]`).
    pub table: Option<&'static [KeyDoc]>,
}

/// A config table whose keys' docs are known at run time; `#[derive(ConfigDocs)]` implements it.
pub trait ConfigDocs {
    /// The table's keys in declaration order.
    const KEYS: &'static [KeyDoc];
}

/// Every leaf key of `T` as a dotted path (`lower.gamma`) with its doc, in declaration order.
pub fn key_docs<T: ConfigDocs>() -> Vec<(String, &'static str)> {
    fn walk(prefix: &str, keys: &[KeyDoc], out: &mut Vec<(String, &'static str)>) {
        for key in keys {
            let path = if prefix.is_empty() {
                key.name.to_string()
            } else {
                format!("{prefix}.{}", key.name)
            };
            match key.table {
                Some(sub) => walk(&path, sub, out),
                None => out.push((path, key.doc)),
            }
        }
    }
    let mut out = Vec::new();
    walk("", T::KEYS, &mut out);
    out
}

/// Width that doc comments are wrapped to, `# ` included.
const DOC_WIDTH: usize = 100;

impl SkildConfig {
    /// The resolved config as TOML with each key's doc comment above it (`skild config show`).
    /// It parses back to the same config.
    pub fn to_documented_toml(&self) -> String {
        let value = self.to_value();
        let mut out = String::new();
        write_table(&mut out, "", SkildConfig::KEYS, &value);
        out
    }
}

/// Plain keys first, then each sub-table under its `[header]`, as TOML requires.
fn write_table(out: &mut String, path: &str, keys: &[KeyDoc], table: &toml::Table) {
    for key in keys.iter().filter(|k| k.table.is_none()) {
        let Some(value) = table.get(key.name) else {
            continue;
        };
        write_doc(out, key.doc);
        out.push_str(&format!("{} = {value}\n", key.name));
    }
    for key in keys {
        let (Some(sub), Some(toml::Value::Table(sub_table))) = (key.table, table.get(key.name))
        else {
            continue;
        };
        let sub_path = if path.is_empty() {
            key.name.to_string()
        } else {
            format!("{path}.{}", key.name)
        };
        if !out.is_empty() {
            out.push('\n');
        }
        write_doc(out, key.doc);
        out.push_str(&format!("[{sub_path}]\n"));
        write_table(out, &sub_path, sub, sub_table);
    }
}

/// `doc` as `# ` comment lines wrapped at `DOC_WIDTH`.
fn write_doc(out: &mut String, doc: &str) {
    let mut line = String::from("#");
    for word in doc.split_whitespace() {
        if line.len() > 1 && line.len() + 1 + word.len() > DOC_WIDTH {
            out.push_str(&line);
            out.push('\n');
            line = String::from("#");
        }
        line.push(' ');
        line.push_str(word);
    }
    out.push_str(&line);
    out.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dotted paths of every leaf value in a TOML table.
    fn leaf_paths(prefix: &str, table: &toml::Table, out: &mut Vec<String>) {
        for (k, v) in table {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => leaf_paths(&path, t, out),
                _ => out.push(path),
            }
        }
    }

    #[test]
    fn every_config_key_has_a_non_empty_doc_and_every_doc_a_key() {
        let docs = key_docs::<SkildConfig>();
        for (path, doc) in &docs {
            assert!(!doc.trim().is_empty(), "{path} has an empty doc");
        }
        let mut documented: Vec<String> = docs.into_iter().map(|(p, _)| p).collect();
        let mut written = Vec::new();
        leaf_paths("", &SkildConfig::default().to_value(), &mut written);
        documented.sort();
        written.sort();
        assert_eq!(
            documented, written,
            "documented keys vs keys a config.toml holds"
        );
        for section in SkildConfig::KEYS {
            assert!(
                !section.doc.trim().is_empty(),
                "[{}] has no doc",
                section.name
            );
        }
    }

    #[test]
    fn documented_toml_prints_docs_beside_values_and_parses_back() {
        let mut cfg = SkildConfig::default();
        cfg.lower.hidden = vec![64, 64];
        let text = cfg.to_documented_toml();
        assert!(text.contains("[lower]\n"), "{text}");
        assert!(text.contains("\nhidden = [64, 64]\n"), "{text}");
        let (_, doc) = key_docs::<SkildConfig>()
            .into_iter()
            .find(|(p, _)| p == "lower.target_update_freq")
            .unwrap();
        assert!(
            text.contains(&format!("# {doc}\ntarget_update_freq = 500\n")),
            "{text}"
        );
        assert!(text
            .lines()
            .all(|l| l.len() <= DOC_WIDTH || !l.starts_with('#')));
        assert_eq!(SkildConfig::from_toml_str(&text, "show").unwrap(), cfg);
    }
}
