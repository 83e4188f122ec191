//! What the command-line tests share: running the binary and showing what it printed.

use std::process::{Command, Output};

/// Runs `cairn` with `args` and waits for it.
pub fn cairn(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cairn"))
        .args(args.iter().map(|a| a.as_ref()))
        .output()
        .expect("runs")
}

/// Both streams, for assertion messages and for searching what the command said.
pub fn text(o: &Output) -> String {
    format!(
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}
