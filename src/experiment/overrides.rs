//! Config files and `--set key=value` overrides as edits of one TOML tree: the defaults
//! serialised, a file merged over them, then each override, then the typed config read back
//! (with `deny_unknown_fields`, so a misspelt key is refused by name). `train`, `reproduce` and
//! `ablation` resolve their configs this way, from the CLI and from library callers alike.

use super::error::{bail, Context, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::Path;

/// Set `key` (dotted) in a TOML tree to `raw`, read as a TOML value (or as a string when it is
/// not one).
pub fn set_key(root: &mut toml::Value, key: &str, raw: &str) -> Result<()> {
    let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("parsed"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .with_context(|| format!("--set {key}: `{}` is not a table", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
    }
    bail!("--set needs KEY=VALUE")
}

/// Merge the TOML file `path` over `tree` (a `--config`).
pub fn merge_file(tree: &mut toml::Value, path: &Path) -> Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    merge_text(tree, &text, &path.display().to_string())
}

/// Merge TOML `text` (from `origin`, for errors) over `tree`.
pub fn merge_text(tree: &mut toml::Value, text: &str, origin: &str) -> Result<()> {
    let file: toml::Table = toml::from_str(text).with_context(|| format!("parsing {origin}"))?;
    merge(tree, toml::Value::Table(file));
    Ok(())
}

/// Apply `KEY=VALUE` overrides (`--set`) to `tree`.
pub fn apply_sets(tree: &mut toml::Value, sets: &[String]) -> Result<()> {
    for kv in sets {
        let (k, v) = kv
            .split_once('=')
            .with_context(|| format!("--set {kv}: expected KEY=VALUE"))?;
        set_key(tree, k.trim(), v.trim())?;
    }
    Ok(())
}

/// `over` merged into `base`: tables key by key, any other value replaced.
pub fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// The sources of a config, in the order they apply: a TOML file, then typed values by dotted
/// key (the CLI's flags), then `KEY=VALUE` overrides.
#[derive(Debug, Clone, Default)]
pub struct Sources<'a> {
    pub file: Option<&'a Path>,
    pub values: Vec<(&'static str, toml::Value)>,
    pub sets: &'a [String],
}

impl Sources<'_> {
    /// `base` with the sources applied, read back as `T`. `what` names the config in errors.
    pub fn resolve<T: DeserializeOwned>(&self, mut base: toml::Value, what: &str) -> Result<T> {
        if let Some(p) = self.file {
            merge_file(&mut base, p)?;
        }
        for (k, v) in &self.values {
            set_key(&mut base, k, &v.to_string())?;
        }
        apply_sets(&mut base, self.sets)?;
        base.try_into().with_context(|| format!("invalid {what}"))
    }
}

/// The TOML tree of `value` (a config's defaults).
pub fn tree_of(value: &impl Serialize) -> toml::Value {
    toml::Value::try_from(value).expect("configs serialise to TOML")
}

/// `value` as a TOML value, for `Sources::values`.
pub fn value_of(value: impl Serialize) -> toml::Value {
    toml::Value::try_from(value).expect("a plain value serialises to TOML")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_parse_toml_values_and_fall_back_to_strings() {
        let mut t = toml::Value::Table(Default::default());
        apply_sets(
            &mut t,
            &["a.b=3".into(), "a.c = dense".into(), "d=[1, 2]".into()],
        )
        .unwrap();
        assert_eq!(t["a"]["b"].as_integer(), Some(3));
        assert_eq!(t["a"]["c"].as_str(), Some("dense"));
        assert_eq!(t["d"].as_array().map(|a| a.len()), Some(2));
        let e = apply_sets(&mut t, &["a.b.c=1".into()]).unwrap_err();
        assert!(e.to_string().contains("`a.b` is not a table"), "{e}");
        let e = apply_sets(&mut t, &["novalue".into()]).unwrap_err();
        assert!(e.to_string().contains("expected KEY=VALUE"), "{e}");
    }
}
