"""Helpers of the Python tests: one `fa-ddqn train` run on configs/ci.toml (for the tests
that read what a run writes), client stubs generated from proto/, and servers started on a
free port that announce their address."""

import importlib
import os
import pathlib
import signal
import subprocess
import sys
import unittest

from grpc_tools import protoc

ROOT = pathlib.Path(__file__).resolve().parents[2]
CI_CONFIG = ROOT / "configs" / "ci.toml"


def fa_ddqn_binary():
    """The `fa-ddqn` binary under test (`FA_DDQN_BIN`); skips the test when it is not set."""
    binary = os.environ.get("FA_DDQN_BIN")
    if not binary:
        raise unittest.SkipTest("FA_DDQN_BIN is not set")
    return binary


def train_ci(binary, run_dir):
    """Trains into `run_dir` (12 iterations, checkpoints at 5, 10 and 12); raises with the
    binary's stderr when it fails."""
    result = subprocess.run(
        [binary, "train", "--config", str(CI_CONFIG), "--run-dir", str(run_dir)],
        capture_output=True,
        text=True,
        timeout=600,
        # One libtorch thread, as in tests/common/mod.rs: much faster beside other work.
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    if result.returncode != 0:
        raise RuntimeError(f"fa-ddqn train failed ({result.returncode}):\n{result.stderr}")
    return pathlib.Path(run_dir)


def compile_proto(out_dir, name):
    """Compiles proto/NAME.proto (e.g. "fa_ddqn/policy/v1/policy") into Python modules with
    grpcio-tools, as any client would; its message and service modules."""
    proto_dir = ROOT / "proto"
    pathlib.Path(out_dir).mkdir(parents=True, exist_ok=True)
    args = [
        "protoc",
        f"-I{proto_dir}",
        f"-I{pathlib.Path(protoc.__file__).parent / '_proto'}",
        f"--python_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        str(proto_dir / f"{name}.proto"),
    ]
    if protoc.main(args) != 0:
        raise RuntimeError(f"grpc_tools.protoc failed on {name}.proto")
    if str(out_dir) not in sys.path:
        sys.path.insert(0, str(out_dir))
    module = name.replace("/", ".")
    return importlib.import_module(f"{module}_pb2"), importlib.import_module(f"{module}_pb2_grpc")


def start_announced(argv, ready, env=None, before=()):
    """Starts ARGV (a server listening on port 0) and reads its stdout up to the line that
    starts with READY and ends with its address; lines that start with one of BEFORE (other
    listeners' addresses) may come first and are kept in `server.announced`. The process and
    the address."""
    server = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env
    )
    server.announced = []
    line = server.stdout.readline()
    while before and line.startswith(tuple(before)):
        server.announced.append(line.strip())
        line = server.stdout.readline()
    if not line.startswith(ready):
        server.kill()
        server.stdout.close()
        raise AssertionError(f"unexpected line from the server: {line!r}")
    return server, line.split()[-1]


def stop_server(server):
    """SIGTERM, then its exit code (30 s at most)."""
    server.send_signal(signal.SIGTERM)
    code = server.wait(timeout=30)
    server.stdout.close()
    return code


def tear_down_server_class(cls):
    """The `tearDownClass` of a test class with `cls.channel`, `cls.server` and `cls.tmp`:
    closes the channel, stops the server (it must exit 0 on SIGTERM), removes the files."""
    cls.channel.close()
    code = stop_server(cls.server)
    cls.tmp.cleanup()
    assert code == 0, f"the server exited with {code} on SIGTERM"
