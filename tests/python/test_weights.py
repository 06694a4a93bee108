"""The weights files that `fa-ddqn train` writes, read by the `safetensors` Python package
as any other tool would: a ci run's policy.safetensors holds float32 tensors under the
var-store names documented in models/src/weights.rs and models/src/qnet.rs, and its
`fa_ddqn.architecture` metadata describes the network.

Run by scripts/test.sh; needs FA_DDQN_BIN (the built binary).
"""

import json
import pathlib
import tempfile
import unittest

import numpy as np
from ci_run import fa_ddqn_binary, train_ci
from safetensors import safe_open
from safetensors.numpy import load_file

# configs/ci.toml: 12 iterations, so the last checkpoint is iter-00000012.
CHECKPOINT = "iter-00000012"
HEAD_WIDTH = 64  # models/src/qnet.rs


class PolicyWeightsTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        binary = fa_ddqn_binary()
        cls.tmp = tempfile.TemporaryDirectory()
        try:
            run = train_ci(binary, pathlib.Path(cls.tmp.name) / "run")
        except Exception:
            cls.tmp.cleanup()
            raise
        checkpoint = run / "checkpoints" / CHECKPOINT
        cls.policy_path = checkpoint / "policy.safetensors"
        cls.policy = load_file(cls.policy_path)
        with safe_open(cls.policy_path, framework="numpy") as f:
            cls.metadata = f.metadata()
            cls.keys = list(f.keys())
        cls.learner = load_file(checkpoint / "learner.safetensors")

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_keys_are_the_var_store_names_of_both_branches_and_the_head(self):
        keys = set(self.policy)
        self.assertEqual(keys, set(self.keys))
        rgb = {k.removeprefix("rgb_trunk.") for k in keys if k.startswith("rgb_trunk.")}
        dsf = {k.removeprefix("dsf_trunk.") for k in keys if k.startswith("dsf_trunk.")}
        self.assertIn("conv0.conv.weight", rgb)
        self.assertEqual(rgb, dsf, "the two branches have the same layout")
        for name in rgb:
            self.assertEqual(
                self.policy[f"rgb_trunk.{name}"].shape, self.policy[f"dsf_trunk.{name}"].shape, name
            )
        for key in ("head_hidden.weight", "head_hidden.bias", "head_out.weight", "head_out.bias"):
            self.assertIn(key, keys)
        prefixes = {k.split(".")[0] for k in keys}
        self.assertEqual(prefixes, {"rgb_trunk", "dsf_trunk", "head_norm", "head_hidden", "head_out"})

    def test_every_tensor_is_finite_float32(self):
        for key, tensor in self.policy.items():
            self.assertEqual(tensor.dtype, np.float32, key)
            self.assertTrue(np.isfinite(tensor).all(), key)

    def test_the_head_maps_64_features_to_one_q_value_per_cell(self):
        self.assertEqual(self.policy["head_out.weight"].shape, (1, HEAD_WIDTH, 1, 1))
        self.assertEqual(self.policy["head_out.bias"].shape, (1,))
        # Each branch reads three channels: R, G, B and D, S, F.
        self.assertEqual(self.policy["rgb_trunk.conv0.conv.weight"].shape[1], 3)
        # The output layer starts at zero: the run's learning steps moved it.
        self.assertGreater(np.abs(self.policy["head_out.weight"]).max(), 0.0)

    def test_metadata_describes_the_architecture(self):
        self.assertIsNotNone(self.metadata)
        architecture = json.loads(self.metadata["fa_ddqn.architecture"])
        self.assertEqual(architecture["network"], "fa-ddqn-qnet")
        self.assertEqual(architecture["trunk"], "small")
        self.assertEqual(architecture["qmap_downsample"], 8)
        self.assertEqual(architecture["input_downsample"], 4)
        self.assertEqual(architecture["heightmap"], 224)
        self.assertEqual(architecture["rotations"], len(architecture["angles_deg"]))
        self.assertEqual(architecture["rotations"], 19)

    def test_the_policy_is_the_learners_online_network(self):
        online = {k.removeprefix("online."): v for k, v in self.learner.items() if k.startswith("online.")}
        self.assertEqual(set(online), set(self.policy))
        for key, tensor in self.policy.items():
            np.testing.assert_array_equal(tensor, online[key], err_msg=key)


if __name__ == "__main__":
    unittest.main()
