"""One `fa-ddqn train` run on configs/ci.toml, for the tests that read what a run writes."""

import os
import pathlib
import subprocess

ROOT = pathlib.Path(__file__).resolve().parents[2]
CI_CONFIG = ROOT / "configs" / "ci.toml"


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
