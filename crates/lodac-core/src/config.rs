//! Layered configuration: built-in defaults < preset < `--config` files (in order) < `--set key=value`.
//!
//! The configuration is a typed struct (the binary's `LodacConfig`) whose fields carry serde defaults and one
//! `///` doc comment each. That doc comment is the single source of the key's meaning: it reaches users
//! through the JSON schema that `schemars` derives from the struct, which this module walks to
//! - reject unknown keys, naming the key, the layer it came from and the nearest valid key;
//! - check each value's type, its range (`#[schemars(range(min = .., max = ..))]`) and, for enums, the
//!   allowed names, before serde ever sees it, so errors name the key, the value and what is allowed;
//! - record where every key's value came from (`lodac config explain`);
//! - generate `docs/config.md` (`lodac config docs`).
//!
//! Layers are plain `toml::Table`s merged key by key, so a preset only lists what it changes.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value as Json;
use toml::{Table, Value};

/// Where a configuration value came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Source {
    /// The struct's built-in default.
    Default,
    /// A named preset (e.g. `debug`), embedded in the binary from `configs/presets/`.
    Preset(String),
    /// A `--config FILE`.
    File(PathBuf),
    /// One `--set key=value` argument.
    Set(String),
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Source::Default => write!(f, "default"),
            Source::Preset(name) => write!(f, "preset `{name}`"),
            Source::File(path) => write!(f, "file {}", path.display()),
            Source::Set(expr) => write!(f, "--set {expr}"),
        }
    }
}

/// Errors of configuration loading and resolution. Each names the key, the value and the layer.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A layer is not valid TOML.
    #[error("{origin} is not valid TOML: {message}")]
    Parse {
        /// The layer.
        origin: Source,
        /// The parser's message.
        message: String,
    },
    /// A config file could not be read.
    #[error("cannot read config file {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// A key that the configuration does not have.
    #[error("unknown config key `{key}` in {origin}{}", suggestion_text(.suggestion))]
    UnknownKey {
        /// The dotted key as written.
        key: String,
        /// The layer it came from.
        origin: Source,
        /// The nearest valid key, if any.
        suggestion: Option<String>,
    },
    /// A value of the wrong type.
    #[error("config key `{key}` in {origin} must be {expected}, got {value}")]
    WrongType {
        /// The dotted key.
        key: String,
        /// The value as written.
        value: String,
        /// What the key takes.
        expected: String,
        /// The layer it came from.
        origin: Source,
    },
    /// A value outside the allowed range or set.
    #[error("config key `{key}` in {origin} has value {value}, but {allowed}")]
    NotAllowed {
        /// The dotted key.
        key: String,
        /// The value as written.
        value: String,
        /// What is allowed.
        allowed: String,
        /// The layer it came from.
        origin: Source,
    },
    /// A `--set` argument that is not `key=value`.
    #[error("--set {expr}: {reason}")]
    BadSet {
        /// The argument.
        expr: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A layer that sets a renamed key under both its old and its new name.
    #[error("{origin} sets both `{old}` and `{new}`: `{old}` is the old name of `{new}`; keep one")]
    RenamedTwice {
        /// The old dotted key.
        old: String,
        /// The new dotted key.
        new: String,
        /// The layer.
        origin: Source,
    },
    /// The merged table passed every key check but serde still rejected it.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

fn suggestion_text(suggestion: &Option<String>) -> String {
    match suggestion {
        Some(key) => format!(" (did you mean `{key}`?)"),
        None => String::new(),
    }
}

/// One layer of configuration: a TOML table and where it came from.
#[derive(Clone, Debug)]
pub struct Layer {
    /// Where the values came from.
    pub source: Source,
    /// The values, nested by section.
    pub table: Table,
}

impl Layer {
    /// Parse a layer from TOML text.
    pub fn from_toml(source: Source, text: &str) -> Result<Self, ConfigError> {
        let table = text.parse::<Table>().map_err(|e| ConfigError::Parse {
            origin: source.clone(),
            message: e.to_string(),
        })?;
        Ok(Self { source, table })
    }

    /// Read a `--config FILE` layer.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Self::from_toml(Source::File(path.to_path_buf()), &text)
    }

    /// One `--set section.key=value` argument. The value is read as a TOML value (`3`, `0.5`, `true`,
    /// `[1, 2]`, `"text"`); anything that is not valid TOML is taken as a plain string, so
    /// `--set env.task=cartpole_swingup` needs no quotes.
    pub fn from_set(expr: &str) -> Result<Self, ConfigError> {
        let bad = |reason: &str| ConfigError::BadSet {
            expr: expr.to_string(),
            reason: reason.to_string(),
        };
        let (key, raw) = expr
            .split_once('=')
            .ok_or_else(|| bad("expected KEY=VALUE"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|part| part.trim().is_empty()) {
            return Err(bad("the key must be dotted names like `section.key`"));
        }
        let raw = raw.trim();
        let value = format!("v = {raw}")
            .parse::<Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| Value::String(raw.to_string()));
        let mut table = Table::new();
        let parts: Vec<&str> = key.split('.').map(str::trim).collect();
        insert_path(&mut table, &parts, value);
        Ok(Self {
            source: Source::Set(expr.to_string()),
            table,
        })
    }
}

fn insert_path(table: &mut Table, parts: &[&str], value: Value) {
    match parts {
        [] => {}
        [last] => {
            table.insert((*last).to_string(), value);
        }
        [first, rest @ ..] => {
            let entry = table
                .entry((*first).to_string())
                .or_insert_with(|| Value::Table(Table::new()));
            if !entry.is_table() {
                *entry = Value::Table(Table::new());
            }
            if let Value::Table(inner) = entry {
                insert_path(inner, rest, value);
            }
        }
    }
}

/// A key that was renamed: layers (presets, `--config` files, `--set`, and the `config.toml` of runs made
/// before the rename) may still use `old`, which is read as `new`. Both are dotted keys of the same
/// section, e.g. `lompo.real_batch_size` -> `lompo.batch_real`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Renamed {
    /// The old dotted key.
    pub old: &'static str,
    /// The new dotted key.
    pub new: &'static str,
}

impl Renamed {
    /// The new key's last part, if `old` is `key` (and the two share their section).
    fn new_name_for(&self, key: &str) -> Option<&'static str> {
        let (old_section, _) = self.old.rsplit_once('.')?;
        let (new_section, new_name) = self.new.rsplit_once('.')?;
        (self.old == key && old_section == new_section).then_some(new_name)
    }
}

/// One use of an old key name by a layer (for a warning: the layer should use the new name).
#[derive(Clone, Debug, PartialEq)]
pub struct RenamedUse {
    /// The rename.
    pub renamed: Renamed,
    /// The layer that used the old name.
    pub origin: Source,
}

/// What the schema says about one leaf key.
#[derive(Clone, Debug)]
pub struct KeyInfo {
    /// Dotted key, e.g. `run.seed`.
    pub key: String,
    /// The field's doc comment.
    pub description: String,
    /// Human-readable type, e.g. `integer`, `number`, `string`, `one of: a, b`.
    pub kind: String,
    /// Allowed range or set, if constrained, e.g. `>= 0`, `in [0, 1]`.
    pub allowed: Option<String>,
    schema: Json,
}

/// The keys of a configuration type, read from its derived JSON schema.
#[derive(Clone, Debug)]
pub struct ConfigSchema {
    /// Leaf keys, by dotted path.
    pub keys: BTreeMap<String, KeyInfo>,
    /// Sections (tables), by dotted path, with their doc comments.
    pub sections: BTreeMap<String, String>,
    /// Old key names that layers may still use ([`resolve_renamed`]).
    pub renamed: Vec<Renamed>,
}

impl ConfigSchema {
    /// The schema of `T`.
    pub fn of<T: JsonSchema>() -> Self {
        let root = schemars::schema_for!(T);
        let root = root.as_value().clone();
        let mut schema = Self {
            keys: BTreeMap::new(),
            sections: BTreeMap::new(),
            renamed: Vec::new(),
        };
        schema.walk(&root, &root, "");
        schema
    }

    fn walk(&mut self, root: &Json, node: &Json, prefix: &str) {
        let Some(props) = resolve_ref(root, node)
            .get("properties")
            .and_then(Json::as_object)
        else {
            return;
        };
        for (name, prop) in props {
            let key = join(prefix, name);
            let target = resolve_ref(root, prop);
            let description = description_of(prop, target);
            if target.get("properties").is_some() && target.get("oneOf").is_none() {
                self.sections.insert(key.clone(), description);
                self.walk(root, target, &key);
            } else {
                let mut merged = target.clone();
                if let (Some(m), Some(p)) = (merged.as_object_mut(), prop.as_object()) {
                    for (k, v) in p {
                        if k != "$ref" {
                            m.insert(k.clone(), v.clone());
                        }
                    }
                }
                let (kind, allowed) = describe(&merged);
                self.keys.insert(
                    key.clone(),
                    KeyInfo {
                        key,
                        description,
                        kind,
                        allowed,
                        schema: merged,
                    },
                );
            }
        }
    }

    /// The valid key nearest to `key` (by edit distance over dotted paths).
    pub fn nearest(&self, key: &str) -> Option<String> {
        self.keys
            .keys()
            .chain(self.sections.keys())
            .map(|candidate| (strsim::damerau_levenshtein(key, candidate), candidate))
            .min()
            .map(|(_, candidate)| candidate.clone())
    }

    /// Check one layer against the schema and merge it into `into`, recording origins.
    fn merge(
        &self,
        layer: &Layer,
        into: &mut Table,
        origins: &mut BTreeMap<String, Source>,
        renamed_uses: &mut Vec<RenamedUse>,
    ) -> Result<(), ConfigError> {
        let table = self.with_new_names(&layer.table, "", &layer.source, renamed_uses)?;
        self.merge_table(&table, "", &layer.source, into, origins)
    }

    /// `table` with every old key name ([`Renamed`]) replaced by its new one.
    fn with_new_names(
        &self,
        table: &Table,
        prefix: &str,
        source: &Source,
        uses: &mut Vec<RenamedUse>,
    ) -> Result<Table, ConfigError> {
        let mut out = Table::new();
        for (name, value) in table {
            let key = join(prefix, name);
            let value = match value {
                Value::Table(inner) if self.sections.contains_key(&key) => {
                    Value::Table(self.with_new_names(inner, &key, source, uses)?)
                }
                other => other.clone(),
            };
            let renamed = self
                .renamed
                .iter()
                .find_map(|r| r.new_name_for(&key).map(|new_name| (*r, new_name)));
            match renamed {
                Some((renamed, new_name)) => {
                    if table.contains_key(new_name) {
                        return Err(ConfigError::RenamedTwice {
                            old: renamed.old.to_string(),
                            new: renamed.new.to_string(),
                            origin: source.clone(),
                        });
                    }
                    uses.push(RenamedUse {
                        renamed,
                        origin: source.clone(),
                    });
                    out.insert(new_name.to_string(), value);
                }
                None => {
                    out.insert(name.clone(), value);
                }
            }
        }
        Ok(out)
    }

    fn merge_table(
        &self,
        table: &Table,
        prefix: &str,
        source: &Source,
        into: &mut Table,
        origins: &mut BTreeMap<String, Source>,
    ) -> Result<(), ConfigError> {
        for (name, value) in table {
            let key = join(prefix, name);
            if self.sections.contains_key(&key) {
                let Value::Table(inner) = value else {
                    return Err(ConfigError::WrongType {
                        key,
                        value: value.to_string(),
                        expected: "a table (it is a section)".into(),
                        origin: source.clone(),
                    });
                };
                let target = into
                    .entry(name.clone())
                    .or_insert_with(|| Value::Table(Table::new()));
                let Value::Table(target) = target else {
                    unreachable_section(&key);
                    continue;
                };
                self.merge_table(inner, &key, source, target, origins)?;
            } else if let Some(info) = self.keys.get(&key) {
                let value = merge_compound(into.get(name), check_value(info, value, source)?);
                into.insert(name.clone(), value);
                origins.insert(key, source.clone());
            } else {
                let key = first_leaf(&key, value);
                return Err(ConfigError::UnknownKey {
                    suggestion: self.nearest(&key),
                    key,
                    origin: source.clone(),
                });
            }
        }
        Ok(())
    }
}

/// A table given for a compound key (a tagged enum such as `lodac.risk`) updates the fields of the value
/// it replaces, so that `--set lodac.risk.alpha=0.5` keeps its `kind`; a table that names another `kind`
/// (the variant tag) replaces the value whole, since the old variant's fields need not exist in the new.
fn merge_compound(old: Option<&Value>, new: Value) -> Value {
    match (old, new) {
        (Some(Value::Table(old)), Value::Table(new))
            if new.get("kind").is_none_or(|k| old.get("kind") == Some(k)) =>
        {
            let mut merged = old.clone();
            merged.extend(new);
            Value::Table(merged)
        }
        (_, new) => new,
    }
}

/// Sections are always tables in a table built from defaults; nothing to do if a layer broke that.
fn unreachable_section(key: &str) {
    debug_assert!(false, "section {key} is not a table");
}

/// The full dotted path of the first leaf under `key` (so an unknown section reports `rn.seed`, not `rn`).
fn first_leaf(key: &str, value: &Value) -> String {
    match value {
        Value::Table(t) => match t.iter().next() {
            Some((name, inner)) => first_leaf(&join(key, name), inner),
            None => key.to_string(),
        },
        _ => key.to_string(),
    }
}

fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

fn resolve_ref<'a>(root: &'a Json, node: &'a Json) -> &'a Json {
    let Some(reference) = node.get("$ref").and_then(Json::as_str) else {
        return node;
    };
    let path = reference.trim_start_matches("#/");
    let mut target = root;
    for part in path.split('/') {
        match target.get(part) {
            Some(next) => target = next,
            None => return node,
        }
    }
    target
}

fn description_of(prop: &Json, target: &Json) -> String {
    prop.get("description")
        .or_else(|| target.get("description"))
        .and_then(Json::as_str)
        .unwrap_or("")
        .to_string()
}

/// Allowed names of a string enum (`oneOf` of `const`/`enum` strings), if the schema is one.
fn enum_names(schema: &Json) -> Option<Vec<String>> {
    if let Some(list) = schema.get("enum").and_then(Json::as_array) {
        return list
            .iter()
            .map(|item| item.as_str().map(str::to_string))
            .collect();
    }
    let variants = schema
        .get("oneOf")
        .or_else(|| schema.get("anyOf"))?
        .as_array()?;
    let mut names = Vec::new();
    for variant in variants {
        if let Some(c) = variant.get("const").and_then(Json::as_str) {
            names.push(c.to_string());
        } else if let Some(list) = variant.get("enum").and_then(Json::as_array) {
            for item in list {
                names.push(item.as_str()?.to_string());
            }
        } else {
            return None;
        }
    }
    Some(names)
}

fn types_of(schema: &Json) -> Vec<String> {
    match schema.get("type") {
        Some(Json::String(t)) => vec![t.clone()],
        Some(Json::Array(list)) => list
            .iter()
            .filter_map(Json::as_str)
            .filter(|t| *t != "null")
            .map(str::to_string)
            .collect(),
        _ => Vec::new(),
    }
}

fn describe(schema: &Json) -> (String, Option<String>) {
    if let Some(names) = enum_names(schema) {
        return (
            "string".into(),
            Some(format!("one of: {}", names.join(", "))),
        );
    }
    if schema.get("oneOf").is_some() {
        return ("table".into(), Some("see the description".into()));
    }
    let types = types_of(schema);
    let mut kind = types.join(" or ");
    if kind == "array" {
        let items = schema.get("items").map(types_of).unwrap_or_default();
        if !items.is_empty() {
            kind = format!("array of {}", items.join(" or "));
        }
    }
    if schema
        .get("type")
        .and_then(Json::as_array)
        .is_some_and(|t| t.iter().any(|x| x == "null"))
    {
        kind = format!("{kind} (optional)");
    }
    let min = schema.get("minimum").and_then(Json::as_f64);
    let max = schema.get("maximum").and_then(Json::as_f64);
    let xmin = schema.get("exclusiveMinimum").and_then(Json::as_f64);
    let xmax = schema.get("exclusiveMaximum").and_then(Json::as_f64);
    let lower = min
        .map(|v| format!(">= {v}"))
        .or(xmin.map(|v| format!("> {v}")));
    let upper = max
        .map(|v| format!("<= {v}"))
        .or(xmax.map(|v| format!("< {v}")));
    let allowed = match (lower, upper) {
        (Some(l), Some(u)) => Some(format!("{l} and {u}")),
        (Some(l), None) => Some(l),
        (None, Some(u)) => Some(u),
        (None, None) => None,
    };
    (kind, allowed)
}

/// Check a value against its key's schema; returns it, with integers widened to floats for `number` keys.
fn check_value(info: &KeyInfo, value: &Value, source: &Source) -> Result<Value, ConfigError> {
    let schema = &info.schema;
    let wrong = |expected: String| ConfigError::WrongType {
        key: info.key.clone(),
        value: value.to_string(),
        expected,
        origin: source.clone(),
    };
    let not_allowed = |allowed: String| ConfigError::NotAllowed {
        key: info.key.clone(),
        value: value.to_string(),
        allowed,
        origin: source.clone(),
    };
    if let Some(names) = enum_names(schema) {
        let Value::String(s) = value else {
            return Err(wrong(format!("a string, one of: {}", names.join(", "))));
        };
        if !names.contains(s) {
            return Err(not_allowed(format!(
                "allowed values are: {}",
                names.join(", ")
            )));
        }
        return Ok(value.clone());
    }
    let types = types_of(schema);
    if types.is_empty() {
        // A tagged enum or another compound type: serde checks it during the final deserialization.
        return Ok(value.clone());
    }
    let value = match (value, types.iter().any(|t| t == "number")) {
        (Value::Integer(i), true) => Value::Float(*i as f64),
        _ => value.clone(),
    };
    let fits = |t: &str| match t {
        "integer" => value.is_integer(),
        "number" => value.is_float(),
        "string" => value.is_str(),
        "boolean" => value.is_bool(),
        "array" => value.is_array(),
        "object" => value.is_table(),
        _ => true,
    };
    if !types.iter().any(|t| fits(t)) {
        let article = |t: &String| match t.as_str() {
            "integer" | "array" | "object" => format!("an {t}"),
            _ => format!("a {t}"),
        };
        return Err(wrong(
            types.iter().map(article).collect::<Vec<_>>().join(" or "),
        ));
    }
    let number = match &value {
        Value::Integer(i) => Some(*i as f64),
        Value::Float(f) => Some(*f),
        _ => None,
    };
    if let Some(x) = number {
        if x.is_nan() {
            return Err(not_allowed("NaN is not allowed".into()));
        }
        let get = |name: &str| schema.get(name).and_then(Json::as_f64);
        let outside = get("minimum").is_some_and(|m| x < m)
            || get("maximum").is_some_and(|m| x > m)
            || get("exclusiveMinimum").is_some_and(|m| x <= m)
            || get("exclusiveMaximum").is_some_and(|m| x >= m);
        if outside {
            let (_, allowed) = describe(schema);
            return Err(not_allowed(format!(
                "it must be {}",
                allowed.unwrap_or_default()
            )));
        }
    }
    Ok(value)
}

/// A resolved configuration: the typed value, the merged table and each key's origin.
#[derive(Clone, Debug)]
pub struct Resolved<T> {
    /// The typed configuration.
    pub value: T,
    /// The merged TOML table it was built from.
    pub table: Table,
    /// Where each leaf key's value came from.
    pub origins: BTreeMap<String, Source>,
    /// The schema of `T`.
    pub schema: ConfigSchema,
    /// Each use of an old key name, by the layer that used it.
    pub renamed_uses: Vec<RenamedUse>,
}

/// Resolve `T` from its defaults and the given layers, in order (later layers win).
pub fn resolve<T>(layers: &[Layer]) -> Result<Resolved<T>, ConfigError>
where
    T: JsonSchema + Serialize + DeserializeOwned + Default,
{
    resolve_renamed(layers, &[])
}

/// [`resolve`], where layers may still use the old names of the keys in `renamed`: each is read as
/// its new name, and [`Resolved::renamed_uses`] says where an old one was used. A layer that sets
/// both names of one key is an error.
pub fn resolve_renamed<T>(layers: &[Layer], renamed: &[Renamed]) -> Result<Resolved<T>, ConfigError>
where
    T: JsonSchema + Serialize + DeserializeOwned + Default,
{
    let mut schema = ConfigSchema::of::<T>();
    schema.renamed = renamed.to_vec();
    let mut table =
        Table::try_from(T::default()).map_err(|e| ConfigError::Invalid(e.to_string()))?;
    let mut origins = BTreeMap::new();
    let mut renamed_uses = Vec::new();
    let defaults = Layer {
        source: Source::Default,
        table: table.clone(),
    };
    schema.merge(&defaults, &mut table, &mut origins, &mut renamed_uses)?;
    for layer in layers {
        schema.merge(layer, &mut table, &mut origins, &mut renamed_uses)?;
    }
    let text = toml::to_string(&table).map_err(|e| ConfigError::Invalid(e.to_string()))?;
    let value: T = toml::from_str(&text).map_err(|e| {
        // A value that passed the schema's checks but not its type's own parsing (a device name):
        // the layered key that fails alone over the defaults is the one to name.
        if let Some(err) = first_failing_key::<T>(&defaults.table, &table, &origins) {
            return err;
        }
        // Compound keys (tagged enums) reach this check too; name those the layers set.
        let compound: Vec<String> = origins
            .iter()
            .filter(|(k, o)| {
                **o != Source::Default && lookup(&table, k).is_some_and(Value::is_table)
            })
            .map(|(k, o)| format!("`{k}` (from {o})"))
            .collect();
        let hint = if compound.is_empty() {
            String::new()
        } else {
            format!(
                "; check {}: set one field with e.g. `--set lodac.risk.alpha=0.5`, or the whole value with \
                 e.g. `--set 'lodac.risk={{kind=\"cvar\",alpha=0.5}}'` (`lodac config docs` lists each key)",
                compound.join(", ")
            )
        };
        ConfigError::Invalid(format!("{}{hint}", e.to_string().trim_end()))
    })?;
    Ok(Resolved {
        value,
        table,
        origins,
        schema,
        renamed_uses,
    })
}

/// The first key set by a layer (not a default) whose value alone, over the defaults, fails `T`'s
/// deserialization, as a [`ConfigError::NotAllowed`] naming the key, the value and its layer.
fn first_failing_key<T: DeserializeOwned>(
    defaults: &Table,
    merged: &Table,
    origins: &BTreeMap<String, Source>,
) -> Option<ConfigError> {
    origins
        .iter()
        .filter(|(_, origin)| **origin != Source::Default)
        .find_map(|(key, origin)| {
            let value = lookup(merged, key)?;
            if value.is_table() {
                return None;
            }
            let mut alone = defaults.clone();
            let parts: Vec<&str> = key.split('.').collect();
            insert_path(&mut alone, &parts, value.clone());
            let text = toml::to_string(&alone).ok()?;
            let e = toml::from_str::<T>(&text).err()?;
            Some(ConfigError::NotAllowed {
                key: key.clone(),
                value: value.to_string(),
                allowed: e.message().trim_end().to_string(),
                origin: origin.clone(),
            })
        })
}

impl<T: Serialize> Resolved<T> {
    /// The resolved configuration as TOML (what `config show` prints and run directories store).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(&self.value).unwrap_or_else(|e| format!("# cannot serialize: {e}\n"))
    }

    /// Each key with its value and origin, grouped by section (what `config explain` prints). The output
    /// is itself valid TOML: each key is preceded by the first paragraph of its doc comment, and followed by
    /// the layer its value came from.
    pub fn explain(&self) -> String {
        let mut out = String::new();
        let mut section: Option<&str> = None;
        for (key, info) in &self.schema.keys {
            let (this_section, name) = key.rsplit_once('.').unwrap_or(("", key.as_str()));
            if section != Some(this_section) {
                if !this_section.is_empty() {
                    out.push_str(&format!("\n[{this_section}]\n"));
                }
                section = Some(this_section);
            }
            let value = lookup(&self.table, key).map(Value::to_string);
            let origin = self
                .origins
                .get(key)
                .map_or("default".to_string(), Source::to_string);
            let paragraph = info.description.split("\n\n").next().unwrap_or("");
            let summary = paragraph.split_whitespace().collect::<Vec<_>>().join(" ");
            let line = match value {
                Some(value) => format!("{name} = {value}"),
                None => format!("# {name} is unset (or at a default left out of config.toml)"),
            };
            out.push_str(&format!("# {summary}\n{line:<40} # from {origin}\n"));
        }
        out.trim_start().to_string()
    }
}

/// Whether `value` is its type's default: for `#[serde(skip_serializing_if = ...)]` on keys added
/// after runs were made, so that their stored `config.toml` (which lacks the key) still matches a
/// resume, and the pipeline's content addresses (hashes of the sections) do not move.
pub fn is_default<T: Default + PartialEq>(value: &T) -> bool {
    *value == T::default()
}

/// The value at a dotted key of a nested table.
pub fn lookup<'a>(table: &'a Table, key: &str) -> Option<&'a Value> {
    let mut parts = key.split('.');
    let mut value = table.get(parts.next()?)?;
    for part in parts {
        value = value.as_table()?.get(part)?;
    }
    Some(value)
}

/// The Markdown reference of every key of `T` (what `config docs` writes to `docs/config.md`).
pub fn markdown_docs<T>(title: &str, intro: &str) -> String
where
    T: JsonSchema + Serialize + Default,
{
    let schema = ConfigSchema::of::<T>();
    let defaults = Table::try_from(T::default()).unwrap_or_default();
    let cell = |s: &str| {
        s.split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
            .replace('|', "\\|")
    };
    let mut out = format!("# {title}\n\n{intro}\n");
    for (section, description) in &schema.sections {
        let keys: Vec<&KeyInfo> = schema
            .keys
            .values()
            .filter(|k| k.key.rsplit_once('.').map(|(s, _)| s) == Some(section.as_str()))
            .collect();
        out.push_str(&format!("\n## `[{section}]`\n\n{}\n", cell(description)));
        if keys.is_empty() {
            continue;
        }
        out.push_str("\n| key | type | default | allowed | meaning |\n|---|---|---|---|---|\n");
        for info in keys {
            let default = lookup(&defaults, &info.key).map_or("(none)".into(), Value::to_string);
            out.push_str(&format!(
                "| `{}` | {} | `{}` | {} | {} |\n",
                info.key,
                cell(&info.kind),
                cell(&default),
                cell(info.allowed.as_deref().unwrap_or("")),
                cell(&info.description)
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    /// A small configuration shaped like the real one.
    #[derive(Serialize, Deserialize, JsonSchema, Default, Debug, PartialEq)]
    #[serde(default, deny_unknown_fields)]
    struct Demo {
        /// Run-wide settings.
        run: DemoRun,
    }

    #[derive(Serialize, Deserialize, JsonSchema, Debug, PartialEq)]
    #[serde(default, deny_unknown_fields)]
    struct DemoRun {
        /// Master seed.
        seed: u64,
        /// A fraction.
        #[schemars(range(min = 0.0, max = 1.0))]
        alpha: f64,
        /// Which kind.
        kind: Kind,
        /// Optional name.
        name: Option<String>,
    }

    #[derive(Serialize, Deserialize, JsonSchema, Debug, PartialEq, Default)]
    #[serde(rename_all = "snake_case")]
    enum Kind {
        #[default]
        First,
        SecondOne,
    }

    impl Default for DemoRun {
        fn default() -> Self {
            Self {
                seed: 1,
                alpha: 0.7,
                kind: Kind::First,
                name: None,
            }
        }
    }

    #[derive(Serialize, Deserialize, JsonSchema, Debug, PartialEq, Default)]
    #[serde(default, deny_unknown_fields)]
    struct WithMeasure {
        /// Section.
        algo: WithMeasureAlgo,
    }

    #[derive(Serialize, Deserialize, JsonSchema, Debug, PartialEq, Default)]
    #[serde(default, deny_unknown_fields)]
    struct WithMeasureAlgo {
        /// A tagged enum.
        risk: Measure,
    }

    #[derive(Serialize, Deserialize, JsonSchema, Debug, PartialEq)]
    #[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
    enum Measure {
        Neutral,
        Cvar { alpha: f64 },
        Wang { eta: f64 },
    }

    impl Default for Measure {
        fn default() -> Self {
            Measure::Cvar { alpha: 0.7 }
        }
    }

    /// A section with a string its type parses itself (as `run.device` is), beside a plain key.
    #[derive(Serialize, Deserialize, JsonSchema, Debug, PartialEq, Default)]
    #[serde(default, deny_unknown_fields)]
    struct WithParsed {
        /// Section.
        run: WithParsedRun,
    }

    #[derive(Serialize, Deserialize, JsonSchema, Debug, PartialEq, Default)]
    #[serde(default, deny_unknown_fields)]
    struct WithParsedRun {
        /// `even:N`, N even.
        #[serde(with = "even")]
        #[schemars(with = "String")]
        slot: u32,
        /// Anything.
        seed: u64,
    }

    mod even {
        use serde::{Deserialize, Deserializer, Serializer};

        pub fn serialize<S: Serializer>(n: &u32, s: S) -> Result<S::Ok, S::Error> {
            s.serialize_str(&format!("even:{n}"))
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
            let text = String::deserialize(d)?;
            text.strip_prefix("even:")
                .and_then(|n| n.parse::<u32>().ok())
                .filter(|n| n % 2 == 0)
                .ok_or_else(|| {
                    serde::de::Error::custom(format!("`{text}` is not `even:N` with N even"))
                })
        }
    }

    #[test]
    fn a_value_its_type_refuses_is_named_with_its_key_and_layer() {
        let set = |e: &str| Layer::from_set(e).expect("set");
        let r = resolve::<WithParsed>(&[set(r#"run.slot="even:4""#)]).expect("resolves");
        assert_eq!(r.value.run.slot, 4);
        let err = resolve::<WithParsed>(&[set("run.seed=3"), set(r#"run.slot="even:3""#)])
            .expect_err("odd");
        let text = err.to_string();
        assert!(
            text.starts_with(
                "config key `run.slot` in --set run.slot=\"even:3\" has value \"even:3\""
            ),
            "{text}"
        );
        assert!(text.contains("is not `even:N` with N even"), "{text}");
        assert!(!text.contains("TOML parse error"), "{text}");
    }

    #[test]
    fn one_field_of_a_tagged_enum_keeps_the_others_and_a_new_kind_replaces_it() {
        let set = |e: &str| Layer::from_set(e).expect("set");
        let r = resolve::<WithMeasure>(&[set("algo.risk.alpha=0.5")]).expect("resolves");
        assert_eq!(r.value.algo.risk, Measure::Cvar { alpha: 0.5 });
        let r = resolve::<WithMeasure>(&[set(r#"algo.risk={kind="wang",eta=0.75}"#)])
            .expect("resolves");
        assert_eq!(r.value.algo.risk, Measure::Wang { eta: 0.75 });
        let r = resolve::<WithMeasure>(&[set(r#"algo.risk={kind="neutral"}"#)]).expect("resolves");
        assert_eq!(r.value.algo.risk, Measure::Neutral);
        // A field the variant lacks: the error names the key and the layer that set it.
        let err = resolve::<WithMeasure>(&[set("algo.risk.eta=0.5")]).expect_err("cvar has no eta");
        let text = err.to_string();
        assert!(
            text.contains("eta") && text.contains("`algo.risk` (from --set algo.risk.eta=0.5)"),
            "{text}"
        );
    }

    fn layer(source: Source, text: &str) -> Layer {
        Layer::from_toml(source, text).expect("valid toml")
    }

    #[test]
    fn layers_apply_in_order_and_origins_are_recorded() {
        let preset = layer(
            Source::Preset("debug".into()),
            "[run]\nseed = 2\nalpha = 0.1",
        );
        let file = layer(Source::File("a.toml".into()), "[run]\nseed = 3");
        let set = Layer::from_set("run.seed=4").expect("set");
        let r = resolve::<Demo>(&[preset.clone(), file.clone(), set]).expect("resolves");
        assert_eq!(r.value.run.seed, 4);
        assert_eq!(r.value.run.alpha, 0.1);
        assert_eq!(r.origins["run.seed"], Source::Set("run.seed=4".into()));
        assert_eq!(r.origins["run.alpha"], Source::Preset("debug".into()));
        assert_eq!(r.origins["run.kind"], Source::Default);
        let r = resolve::<Demo>(&[preset, file]).expect("resolves");
        assert_eq!(r.value.run.seed, 3);
        let explained = r.explain();
        let line = format!("{:<40} # from file a.toml\n", "seed = 3");
        assert!(
            explained.contains("[run]\n") && explained.contains(&line),
            "{explained}"
        );
        assert!(explained.parse::<Table>().is_ok(), "explain output is TOML");
    }

    #[test]
    fn unknown_key_names_key_source_and_nearest() {
        let err = resolve::<Demo>(&[layer(Source::File("x.toml".into()), "[run]\nsed = 3")])
            .expect_err("unknown");
        let msg = err.to_string();
        assert!(msg.contains("`run.sed`") && msg.contains("x.toml"), "{msg}");
        assert!(msg.contains("did you mean `run.seed`"), "{msg}");
        let err = resolve::<Demo>(&[Layer::from_set("rn.seed=1").expect("set")]).expect_err("x");
        assert!(err.to_string().contains("`rn.seed`"), "{err}");
    }

    #[test]
    fn wrong_type_names_key_value_and_expected() {
        let err =
            resolve::<Demo>(&[Layer::from_set("run.seed=abc").expect("set")]).expect_err("type");
        let msg = err.to_string();
        assert!(
            msg.contains("`run.seed`") && msg.contains("\"abc\""),
            "{msg}"
        );
        assert!(msg.contains("must be an integer"), "{msg}");
        let err = resolve::<Demo>(&[layer(Source::Default, "run = 3")]).expect_err("section");
        assert!(err.to_string().contains("it is a section"), "{err}");
    }

    #[test]
    fn out_of_range_and_enum_values_say_what_is_allowed() {
        let err =
            resolve::<Demo>(&[Layer::from_set("run.alpha=1.5").expect("set")]).expect_err("range");
        let msg = err.to_string();
        assert!(msg.contains("`run.alpha`") && msg.contains("1.5"), "{msg}");
        assert!(msg.contains(">= 0 and <= 1"), "{msg}");
        let err =
            resolve::<Demo>(&[Layer::from_set("run.kind=third").expect("set")]).expect_err("enum");
        assert!(err.to_string().contains("first, second_one"), "{err}");
        let err =
            resolve::<Demo>(&[Layer::from_set("run.seed=-1").expect("set")]).expect_err("unsigned");
        assert!(err.to_string().contains(">= 0"), "{err}");
    }

    #[test]
    fn integers_widen_to_floats_and_strings_need_no_quotes() {
        let r = resolve::<Demo>(&[
            Layer::from_set("run.alpha=1").expect("set"),
            Layer::from_set("run.kind=second_one").expect("set"),
            Layer::from_set("run.name = my run").expect("set"),
        ])
        .expect("resolves");
        assert_eq!(r.value.run.alpha, 1.0);
        assert_eq!(r.value.run.kind, Kind::SecondOne);
        assert_eq!(r.value.run.name.as_deref(), Some("my run"));
    }

    #[test]
    fn bad_set_and_bad_toml_are_errors() {
        assert!(Layer::from_set("noequals").is_err());
        assert!(Layer::from_set(".a=1").is_err());
        let err = Layer::from_toml(Source::File("f.toml".into()), "[run\n").expect_err("toml");
        assert!(err.to_string().contains("f.toml"), "{err}");
        let err = Layer::from_file(Path::new("/no/such/file.toml")).expect_err("io");
        assert!(err.to_string().contains("/no/such/file.toml"), "{err}");
    }

    #[test]
    fn docs_list_every_key_with_default_and_meaning() {
        let md = markdown_docs::<Demo>("Config", "intro");
        assert!(md.contains("## `[run]`"), "{md}");
        assert!(
            md.contains("| `run.alpha` | number | `0.7` | >= 0 and <= 1 | A fraction. |"),
            "{md}"
        );
        assert!(md.contains("one of: first, second_one"), "{md}");
    }

    const OLD_SEED: Renamed = Renamed {
        old: "run.old_seed",
        new: "run.seed",
    };

    #[test]
    fn an_old_key_name_is_read_as_its_new_one_and_its_use_is_reported() {
        let file = layer(
            Source::File("old.toml".into()),
            "[run]\nold_seed = 9\nalpha = 0.5",
        );
        let r = resolve_renamed::<Demo>(&[file], &[OLD_SEED]).expect("resolves");
        assert_eq!((r.value.run.seed, r.value.run.alpha), (9, 0.5));
        assert_eq!(
            r.renamed_uses,
            vec![RenamedUse {
                renamed: OLD_SEED,
                origin: Source::File("old.toml".into())
            }]
        );
        assert_eq!(r.origins["run.seed"], Source::File("old.toml".into()));
        // Through `--set` too, and a later layer's new name wins over an earlier layer's old one.
        let old = Layer::from_set("run.old_seed=4").expect("set");
        let new = Layer::from_set("run.seed=5").expect("set");
        let r = resolve_renamed::<Demo>(&[old, new], &[OLD_SEED]).expect("resolves");
        assert_eq!(r.value.run.seed, 5);
        // Without the rename the old name is an unknown key, as before.
        let err = resolve::<Demo>(&[Layer::from_set("run.old_seed=4").expect("set")])
            .expect_err("unknown");
        assert!(
            err.to_string()
                .contains("unknown config key `run.old_seed`"),
            "{err}"
        );
    }

    #[test]
    fn a_layer_with_both_names_of_a_key_is_an_error_naming_both() {
        let both = layer(
            Source::File("both.toml".into()),
            "[run]\nold_seed = 9\nseed = 3",
        );
        let err = resolve_renamed::<Demo>(&[both], &[OLD_SEED]).expect_err("both");
        let text = err.to_string();
        assert!(
            text.contains("both.toml")
                && text.contains("`run.old_seed`")
                && text.contains("`run.seed`"),
            "{text}"
        );
    }

    #[test]
    fn a_rename_across_sections_is_not_applied() {
        let across = Renamed {
            old: "other.seed",
            new: "run.seed",
        };
        assert_eq!(across.new_name_for("other.seed"), None);
        assert_eq!(OLD_SEED.new_name_for("run.old_seed"), Some("seed"));
        assert_eq!(OLD_SEED.new_name_for("run.seed"), None);
    }
}
