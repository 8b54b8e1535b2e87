//! Standard output that a closed pipe does not turn into a panic.
//!
//! `println!` panics when stdout's reader has gone (`lodac env list | head -1`, `lodac experiment
//! status ... | less` quit early): Rust ignores `SIGPIPE`, so the write returns `EPIPE`, and
//! `println!` turns that into "failed printing to stdout" with a backtrace hint. Every command prints
//! through this module's `outln!` and `out!` instead. On a broken pipe the process exits at once with
//! status 141 (`128 + SIGPIPE`), as a C tool killed by the signal would, so shells and
//! `set -o pipefail` see what they see for `cat`; any other write error (a full disk behind `> file`)
//! is named on stderr with exit status 1. Nothing is lost either way: stdout only carries reports
//! whose files are already written.

use std::fmt::Arguments;
use std::io::{self, Write};

/// Exit status after a broken pipe: `128 + SIGPIPE`, what a shell reports for a tool the signal killed.
pub const BROKEN_PIPE_STATUS: i32 = 141;

/// Write `args` to stdout and flush; exit the process on a write error (see the module docs).
pub fn write(args: Arguments<'_>) {
    let mut stdout = io::stdout().lock();
    if let Err(error) = stdout.write_fmt(args).and_then(|()| stdout.flush()) {
        if error.kind() == io::ErrorKind::BrokenPipe {
            std::process::exit(BROKEN_PIPE_STATUS);
        }
        eprintln!("error: cannot write to standard output: {error}");
        std::process::exit(1);
    }
}

/// `print!` through [`write()`].
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::output::write(format_args!($($arg)*))
    };
}

/// `println!` through [`write()`].
macro_rules! outln {
    () => {
        $crate::output::write(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::output::write(format_args!("{}\n", format_args!($($arg)*)))
    };
}
