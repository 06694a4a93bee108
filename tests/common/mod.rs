//! Helpers shared by the end-to-end tests of the `fa-ddqn` binary (`tests/cli.rs`,
//! `tests/train.rs`, `tests/cluster.rs`).

// Each test binary uses a subset of these helpers.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// A command running the `fa-ddqn` binary built for these tests, with one libtorch
/// (OpenMP) thread: the harness runs tests side by side, and oversubscribed OpenMP threads
/// spin. On the 2-core CI machine beside a training run, a ci eval took 33 s with
/// libtorch's default threads and 3.4 s with one.
pub fn command() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_fa-ddqn"));
    command.env("OMP_NUM_THREADS", "1");
    command
}

/// Runs `fa-ddqn ARGS…` to completion.
pub fn fa_ddqn(args: &[&str]) -> Output {
    command().args(args).output().expect("run fa-ddqn")
}

/// The process's stderr, lossily decoded.
pub fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// Width, height and colour type of the PNG at `path`.
pub fn png_size(path: &Path) -> (u32, u32, png::ColorType) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let decoder = png::Decoder::new(std::io::BufReader::new(file));
    let reader = decoder
        .read_info()
        .unwrap_or_else(|e| panic!("{} is not a PNG: {e}", path.display()));
    let info = reader.info();
    (info.width, info.height, info.color_type)
}
