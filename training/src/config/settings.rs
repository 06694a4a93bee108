//! Settings from the command line: `--set KEY=VALUE` sets one key of the resolved config
//! (the file with the files it [`extends`](super::extends) and every default filled in, as
//! `fa-ddqn config` prints it), before the command's own flags. KEY is a dotted TOML key
//! (`learner.optimiser.learning_rate`); VALUE is a TOML value (`2`, `1e-4`, `true`, `[0.1,
//! 0.2]`, `{ kind = "adam", learning_rate = 5e-4, weight_decay = 0.0 }`, `"text"`), and a VALUE
//! that is not one is taken as a string, so `--set train.system=fa-dqn` needs no quotes. A
//! table VALUE replaces the key's whole table (so a `kind` changes with its keys); a dotted
//! KEY changes one key and keeps the rest of its tables.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use super::RunConfig;
use crate::error::{Result, TrainingError};

/// `config` (read from `file`, or the defaults) with each of `settings` set in order in its
/// resolved table (every default filled in).
///
/// When the settings do not read, the first that does not fit the file alone is named (an
/// unknown key, a wrong type, a `kind` without its keys); when each fits alone, all the
/// layers are.
pub(super) fn set_all(
    config: RunConfig,
    file: Option<&Path>,
    settings: &[Setting],
) -> Result<RunConfig> {
    if settings.is_empty() {
        return Ok(config);
    }
    let resolved = toml::Table::try_from(&config).map_err(|e| TrainingError::Internal {
        what: "write the resolved config as a table",
        reason: e.to_string(),
    })?;
    let set = |settings: &mut dyn Iterator<Item = &Setting>| {
        let mut table = resolved.clone();
        for setting in settings {
            setting.apply(&mut table);
        }
        toml::Value::Table(table).try_into::<RunConfig>()
    };
    let source = match set(&mut settings.iter()) {
        Ok(config) => return Ok(config),
        Err(source) => source,
    };
    for setting in settings {
        if let Err(source) = set(&mut std::iter::once(setting)) {
            return Err(TrainingError::ConfigSetting {
                setting: setting.to_string(),
                source,
            });
        }
    }
    let file = file.map_or("the defaults".to_owned(), |p| {
        format!("config file `{}`", p.display())
    });
    Err(TrainingError::ConfigLayers {
        layers: format!("{file}, {}", listed(settings)),
        source,
    })
}

/// The settings as they were given, `` `--set A=1`, `--set B=2` ``, for messages.
pub(super) fn listed(settings: &[Setting]) -> String {
    settings
        .iter()
        .map(|s| format!("`--set {s}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// One `--set KEY=VALUE`: the key's path and the value it sets.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// The argument as given (`KEY=VALUE`), for messages.
    text: String,
    /// The key's path of tables, outermost first (`a.b` is `["a", "b"]`).
    path: Vec<String>,
    /// The value.
    value: toml::Value,
}

/// Why a `--set` argument is not a setting.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{text}` is not KEY=VALUE: {reason}")]
pub struct SettingError {
    text: String,
    reason: String,
}

impl Setting {
    /// Sets the key in `table`: the tables on its path are made where missing (and replace a
    /// value that is not a table, which the config's reader then refuses), the value
    /// replaces what the key held.
    pub(super) fn apply(&self, table: &mut toml::Table) {
        let Some((last, tables)) = self.path.split_last() else {
            return;
        };
        let mut at = table;
        for key in tables {
            let entry = at
                .entry(key.clone())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if !entry.is_table() {
                *entry = toml::Value::Table(toml::Table::new());
            }
            let toml::Value::Table(inner) = entry else {
                return;
            };
            at = inner;
        }
        at.insert(last.clone(), self.value.clone());
    }
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

impl FromStr for Setting {
    type Err = SettingError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let error = |reason: &str| SettingError {
            text: text.to_owned(),
            reason: reason.to_owned(),
        };
        if text.contains(['\n', '\r']) {
            return Err(error("a setting is one line"));
        }
        let Some((key, value)) = text.split_once('=') else {
            return Err(error("there is no `=`"));
        };
        let (key, value) = (key.trim(), value.trim());
        if key.is_empty() {
            return Err(error("the key before `=` is empty"));
        }
        if value.is_empty() {
            return Err(error(
                "the value after `=` is empty (write `\"\"` for an empty string)",
            ));
        }
        // The key alone, with a value that is certainly one: a key TOML does not read (a
        // space inside, a stray `#` or `[`) fails here, not as a string value below.
        let mut keyed: toml::Table = format!("{key} = 0")
            .parse()
            .map_err(|_| error("the key is not a dotted TOML key (as `learner.optimiser.lr`)"))?;
        let mut path = Vec::new();
        while let Some((name, inner)) = keyed.into_iter().next() {
            path.push(name);
            match inner {
                toml::Value::Table(inner) => keyed = inner,
                _ => break,
            }
        }
        let layer = match format!("x = {value}").parse::<toml::Table>() {
            // A comment after the value (`1 # …`) would be read as TOML drops it: refuse a
            // `#` outside a value TOML reads whole, so what was typed is what is set.
            Ok(layer) if !value.contains('#') || quoted_or_bracketed(value) => layer,
            _ => toml::Table::from_iter([("x".to_owned(), value.to_owned().into())]),
        };
        let value = layer
            .into_iter()
            .next()
            .map(|(_, v)| v)
            .ok_or_else(|| error("the value cannot be read"))?;
        Ok(Self {
            text: text.to_owned(),
            path,
            value,
        })
    }
}

/// Whether `value` is a string, array or inline table as a whole, so a `#` in it is its own.
fn quoted_or_bracketed(value: &str) -> bool {
    let ends = |open: char, close: char| value.starts_with(open) && value.ends_with(close);
    ends('"', '"') || ends('\'', '\'') || ends('[', ']') || ends('{', '}')
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn value_of(text: &str) -> toml::Value {
        text.parse::<Setting>().unwrap().value
    }

    #[test]
    fn values_are_toml_values_and_anything_else_a_string() {
        assert_eq!(value_of("train.iterations=20"), toml::Value::Integer(20));
        assert_eq!(
            value_of("learner.optimiser.lr = 1e-4"),
            toml::Value::Float(1e-4)
        );
        assert_eq!(value_of("a.b=true"), toml::Value::Boolean(true));
        assert_eq!(value_of("train.system=fa-dqn"), "fa-dqn".into());
        assert_eq!(value_of("train.run_dir=runs/x #1"), "runs/x #1".into());
        assert_eq!(value_of("a=\"has # inside\""), "has # inside".into());
        assert_eq!(value_of("a=2 # a comment"), "2 # a comment".into());
        assert_eq!(
            value_of("a=[0.5, 1.0]"),
            toml::Value::Array(vec![0.5.into(), 1.0.into()])
        );
        let table = value_of("learner.lr_schedule={ kind = \"linear\" }");
        assert_eq!(table.get("kind").unwrap().as_str(), Some("linear"));
    }

    #[test]
    fn a_dotted_key_sets_one_key_and_a_table_value_replaces_the_table() {
        let mut table: toml::Table =
            "[learner.optimiser]\nkind = \"sgd\"\nmomentum = 0.9\n[train]\nseed = 1\n"
                .parse()
                .unwrap();
        let setting: Setting = "learner.optimiser.learning_rate=0.001".parse().unwrap();
        assert_eq!(setting.path, ["learner", "optimiser", "learning_rate"]);
        assert_eq!(setting.to_string(), "learner.optimiser.learning_rate=0.001");
        setting.apply(&mut table);
        assert_eq!(
            table["learner"]["optimiser"]["learning_rate"].as_float(),
            Some(0.001)
        );
        assert_eq!(
            table["learner"]["optimiser"]["momentum"].as_float(),
            Some(0.9)
        );
        "learner.optimiser={ kind = \"adam\" }"
            .parse::<Setting>()
            .unwrap()
            .apply(&mut table);
        let optimiser = table["learner"]["optimiser"].as_table().unwrap();
        assert_eq!(optimiser.len(), 1, "{optimiser:?}");
        // A quoted key part is one key, dots and all; a new table is made on the way.
        let quoted: Setting = "a.\"b.c\".d=1".parse().unwrap();
        assert_eq!(quoted.path, ["a", "b.c", "d"]);
        "train.seed.x=2"
            .parse::<Setting>()
            .unwrap()
            .apply(&mut table);
        assert_eq!(table["train"]["seed"]["x"].as_integer(), Some(2));
    }

    #[test]
    fn malformed_settings_are_refused_saying_why() {
        for (text, why) in [
            ("train.iterations", "no `=`"),
            ("=3", "key before `=` is empty"),
            ("train.iterations=", "value after `=` is empty"),
            ("train iterations=3", "not a dotted TOML key"),
            ("a=1\nb=2", "one line"),
        ] {
            let message = text.parse::<Setting>().unwrap_err().to_string();
            assert!(message.contains(why), "{text:?}: {message}");
            assert!(message.contains("is not KEY=VALUE"), "{message}");
        }
    }

    proptest! {
        #[test]
        fn any_argument_parses_or_is_refused_without_panic(text in "\\PC{0,40}") {
            let _ = text.parse::<Setting>();
        }

        #[test]
        fn an_integer_or_a_plain_word_is_set_as_given(
            key in "[a-z_]{1,8}(\\.[a-z_]{1,8}){0,3}",
            n in any::<i64>(),
            word in "[a-z][a-z0-9/_-]{0,12}",
        ) {
            prop_assert_eq!(value_of(&format!("{key}={n}")), toml::Value::Integer(n));
            let expected = match word.as_str() {
                "true" => toml::Value::Boolean(true),
                "false" => toml::Value::Boolean(false),
                "inf" | "nan" => return Ok(()),
                _ => toml::Value::String(word.clone()),
            };
            prop_assert_eq!(value_of(&format!("{key}={word}")), expected);
        }
    }
}
