"""The TensorBoard event files that `fa-ddqn train` writes, read by TensorBoard's own reader
(`EventAccumulator`, what `tensorboard --logdir` uses): a ci run (configs/ci.toml: 12
iterations, checkpoints at 5 and 10, windows of 4 iterations) leaves one file per checkpoint
with the windows completed since the last, and each scalar equals what its window of
`metrics.csv` says.

Run by scripts/test.sh; needs FA_DDQN_BIN (the built binary).
"""

import csv
import pathlib
import tempfile
import unittest

from ci_run import fa_ddqn_binary, train_ci
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

WINDOW = 4  # configs/ci.toml: train.curve_window
ITERATIONS = 12


class TensorBoardTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        binary = fa_ddqn_binary()
        cls.tmp = tempfile.TemporaryDirectory()
        try:
            run = train_ci(binary, pathlib.Path(cls.tmp.name) / "run")
        except Exception:
            cls.tmp.cleanup()
            raise
        cls.tb = run / "tensorboard"
        cls.acc = EventAccumulator(str(cls.tb), size_guidance={"scalars": 0})
        cls.acc.Reload()
        with open(run / "metrics.csv", newline="") as f:
            cls.rows = list(csv.DictReader(f))

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def window_rows(self, end):
        return [r for r in self.rows if end - WINDOW <= int(r["iteration"]) < end]

    def scalars(self, tag):
        return [(e.step, e.value) for e in self.acc.Scalars(tag)]

    def test_one_file_per_checkpoint_in_training_order(self):
        names = sorted(p.name for p in self.tb.iterdir())
        self.assertEqual(
            names,
            [f"events.out.tfevents.{end:010d}.fa-ddqn" for end in (4, 8, 12)],
        )

    def test_the_curves_series_are_there(self):
        tags = set(self.acc.Tags()["scalars"])
        for tag in [
            "learning/loss",
            "value/q_greedy",
            "value/observed_return",
            "reward_cause/grasp",
            "acted_on/target",
            "acted_on/fixture",
            "exploration/epsilon",
            "exploration/refused",
        ]:
            self.assertIn(tag, tags)
        phases = {r["scenes"] for r in self.rows if r["end"]}
        self.assertTrue(phases)
        for phase in phases:
            self.assertIn(f"success/{phase}", tags)

    def test_each_window_is_written_once_at_its_last_iteration(self):
        steps = [s for s, _ in self.scalars("exploration/epsilon")]
        self.assertEqual(steps, list(range(WINDOW, ITERATIONS + 1, WINDOW)))

    def test_values_match_metrics_csv(self):
        for step, value in self.scalars("exploration/epsilon"):
            last = self.window_rows(step)[-1]
            self.assertAlmostEqual(value, 100 * float(last["epsilon"]), places=3)
        for step, value in self.scalars("acted_on/target"):
            rows = self.window_rows(step)
            share = 100 * sum(r["acted_on"] == "target" for r in rows) / len(rows)
            self.assertAlmostEqual(value, share, places=3)
        phases = {r["scenes"] for r in self.rows if r["end"]}
        for phase in phases:
            for step, value in self.scalars(f"success/{phase}"):
                ended = [r for r in self.window_rows(step) if r["end"] and r["scenes"] == phase]
                self.assertTrue(ended, f"success/{phase} at {step} without an episode end")
                share = 100 * sum(r["grasp_success"] == "true" for r in ended) / len(ended)
                self.assertAlmostEqual(value, share, places=3)
        for step, value in self.scalars("learning/loss"):
            losses = [float(r["loss"]) for r in self.window_rows(step) if r["loss"]]
            self.assertAlmostEqual(value, sum(losses) / len(losses), places=4)


if __name__ == "__main__":
    unittest.main()
