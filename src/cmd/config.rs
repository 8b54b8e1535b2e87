//! `lodac config show | explain | docs`.

use anyhow::{Context, bail};

use crate::cli::ConfigCommand;
use crate::config::{docs_markdown, resolve_args};

/// Run a `config` subcommand.
pub fn run(command: ConfigCommand) -> anyhow::Result<()> {
    match command {
        ConfigCommand::Show(args) => out!("{}", resolve_args(&args)?.to_toml()),
        ConfigCommand::Explain(args) => out!("{}", resolve_args(&args)?.explain()),
        ConfigCommand::Docs { out, check } => {
            let text = docs_markdown();
            if check {
                let current = std::fs::read_to_string(&out)
                    .with_context(|| format!("reading {}", out.display()))?;
                if current != text {
                    bail!(
                        "{} is stale: run `lodac config docs` and commit it",
                        out.display()
                    );
                }
                outln!("{} is up to date", out.display());
            } else {
                if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
                    std::fs::create_dir_all(parent)
                        .with_context(|| format!("creating {}", parent.display()))?;
                }
                lodac_core::fs::atomic_write(&out, text)?;
                outln!("wrote {}", out.display());
            }
        }
    }
    Ok(())
}
