//! Helpers shared by the end-to-end tests of the `fa-ddqn` binary (`tests/cli.rs`,
//! `tests/train.rs`, `tests/cluster.rs`, `tests/chaos.rs`, `tests/compose.rs`).

// Each test binary uses a subset of these helpers.
#![allow(dead_code)]

pub mod roles;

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

/// The body of `GET /metrics` at `addr`, which must answer.
pub fn scrape(addr: &str) -> String {
    try_scrape(addr).unwrap_or_else(|e| panic!("{e}"))
}

/// The body of `GET /metrics` at `addr`, or why there is none (not listening yet, not 200).
pub fn try_scrape(addr: &str) -> Result<String, String> {
    use std::io::{Read, Write};
    let mut stream =
        std::net::TcpStream::connect(addr).map_err(|e| format!("cannot connect to {addr}: {e}"))?;
    stream
        .write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
        .and_then(|()| {
            let mut text = String::new();
            stream.read_to_string(&mut text).map(|_| text)
        })
        .map_err(|e| format!("{addr}: {e}"))
        .and_then(|text| {
            if text.starts_with("HTTP/1.1 200") {
                Ok(text)
            } else {
                Err(format!("{addr} answered:\n{text}"))
            }
        })
}

/// The value of the sample `name{…}` in a Prometheus text.
pub fn sample(text: &str, name: &str) -> f64 {
    text.lines()
        .find(|l| l.starts_with(&format!("{name}{{")))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {name} in\n{text}"))
}
