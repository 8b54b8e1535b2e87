//! The configuration layers (`lodac_core::config`) on arbitrary text: lines that start with `--set `
//! are `--set` arguments, the rest is a `--config` TOML file, resolved over a configuration shaped
//! like lodac's (sections, numbers with ranges, lists, an optional value and a tagged enum, the
//! risk measure, whose one-field `--set` merges into its table), with two renamed keys (an old name
//! read as its new one, as lodac reads `lompo.real_batch_size`). It must return an error, never
//! panic, and a resolved configuration must print (`config show`, `config explain`).
#![no_main]

use libfuzzer_sys::fuzz_target;
use lodac_core::config::{Layer, Renamed, Source, resolve_renamed};
use lodac_core::risk::RiskMeasure;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
struct Agent {
    #[schemars(range(min = 0.0, max = 1.0))]
    lr: f64,
    #[schemars(range(min = 1, max = 65536))]
    hidden: usize,
    layers: Vec<usize>,
    target_entropy: Option<f64>,
    risk: RiskMeasure,
    name: String,
    autotune: bool,
}

impl Default for Agent {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            hidden: 256,
            layers: vec![256, 256],
            target_entropy: None,
            risk: RiskMeasure::Cvar { alpha: 0.7 },
            name: "lodac".into(),
            autotune: false,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
struct Config {
    agent: Agent,
    other: Agent,
}

/// Old names of two keys, as `lodac`'s `RENAMED_KEYS` (one leaf, one compound).
const RENAMED: &[Renamed] = &[
    Renamed {
        old: "agent.size",
        new: "agent.hidden",
    },
    Renamed {
        old: "other.measure",
        new: "other.risk",
    },
];

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (mut sets, mut file) = (Vec::new(), String::new());
    for line in text.lines() {
        match line.strip_prefix("--set ") {
            Some(expr) => sets.push(expr),
            None => {
                file.push_str(line);
                file.push('\n');
            }
        }
    }
    let mut layers = Vec::new();
    match Layer::from_toml(Source::File("fuzz.toml".into()), &file) {
        Ok(layer) => layers.push(layer),
        Err(e) => {
            let _ = e.to_string();
        }
    }
    for expr in sets {
        match Layer::from_set(expr) {
            Ok(layer) => layers.push(layer),
            Err(e) => {
                let _ = e.to_string();
            }
        }
    }
    match resolve_renamed::<Config>(&layers, RENAMED) {
        Ok(resolved) => {
            let _ = (resolved.to_toml(), resolved.explain());
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
