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
