//! Version strings with the git commit recorded by build.rs.

/// `lodac --version`: the crate version and the commit.
pub const SHORT: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("LODAC_GIT_COMMIT"),
    ")"
);

/// `lodac --version` in full (clap prints this for `--version`; `-V` prints [`SHORT`]).
pub const LONG: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    "\ncommit: ",
    env!("LODAC_GIT_COMMIT"),
    "\ndirty: ",
    env!("LODAC_GIT_DIRTY")
);

/// The facts about this binary that each run records in `run.json`: version, and the git commit and
/// dirty flag that build.rs read (`None` when the build was not in a git checkout).
pub fn build_info() -> lodac_log::run_dir::BuildInfo {
    let commit = env!("LODAC_GIT_COMMIT");
    lodac_log::run_dir::BuildInfo {
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_commit: (!commit.is_empty()).then(|| commit.to_string()),
        git_dirty: env!("LODAC_GIT_DIRTY").parse().ok(),
    }
}
