"""A PyTorch reference of the Q-network and learning step that `fa-ddqn bench` times, written
from this project's model description (models/src/qnet.rs, models/src/layers.rs,
learner/src/learner.rs, learner/src/dqn.rs) in eager PyTorch, so that the two can be timed
side by side (`scripts/bench-vs-pytorch.sh` runs both, one after the other).

The same network: two trunks (RGB and D-S-F) of 3x3 convolutions with GroupNorm and ReLU
(`small`: 16, 32, 64 channels at stride 2, then 64 at stride 1; `small-wide` adds two dilated
3x3 layers, dilation 2 and 4), the input average-pooled by `input_downsample`, zero-padded to
the smallest side >= side*sqrt(2) that is a multiple of 32 and keeps Q-map cells aligned
(both once per state before the per-rotation copies when every rotation is evaluated),
rotated by each angle (affine grid + bilinear grid sample), trunk features added, rotated back,
a 1x1 ConvNorm + 1x1 conv (64) + ReLU + 1x1 conv (1, zero-initialised) head, bilinear upsampling
to the Q-map side and the crop. The same step: Double DQN (online network picks the best valid
action of s' over every rotation, target network values it), the executed rotation's Q-map of
s, the occupancy-masked importance-weighted Huber loss (action cell weight 1, free cells 0.01),
gradient clipping at norm 10, Adam. `select` is one state through every rotation and a masked
argmax.

What is not the network is left out here and counted in ours: building the input tensors
from stored observations and the valid-action masks from the occupancy (ours computes them per
step in Rust; here they are made once, before timing).

    .deps/pytorch/bin/python scripts/pytorch_reference.py [--threads N] [--batch 2]
        [--rotations 16] [--reps 5]
"""

import argparse
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

SIDE = 224
HEAD_WIDTH = 64
GAMMA = 0.95
BACKGROUND_WEIGHT = 0.01
HUBER_DELTA = 1.0
MAX_GRAD_NORM = 10.0
LEARNING_RATE = 2e-4


def groups_for(channels):
    return next(g for g in range(8, 0, -1) if channels % g == 0)


class ConvNorm(nn.Module):
    def __init__(self, inputs, outputs, kernel, stride, dilation=1, relu=True):
        super().__init__()
        self.conv = nn.Conv2d(inputs, outputs, kernel, stride=stride,
                              padding=dilation * (kernel // 2), dilation=dilation, bias=False)
        self.norm = nn.GroupNorm(groups_for(outputs), outputs)
        self.relu = relu

    def forward(self, x):
        y = self.norm(self.conv(x))
        return F.relu(y) if self.relu else y


def trunk(kind, inputs):
    widths = [(inputs, 16, 2, 1), (16, 32, 2, 1), (32, 64, 2, 1), (64, 64, 1, 1)]
    if kind == "small-wide":
        widths += [(64, 64, 1, 2), (64, 64, 1, 4)]
    return nn.Sequential(*[ConvNorm(a, b, 3, s, d) for a, b, s, d in widths])


def padded_side(side, cell):
    padded = math.ceil(side * math.sqrt(2))
    while padded % 32 or (padded - side) % (2 * cell):
        padded += 1
    return padded


def rotate(images, angles_deg, inverse):
    sign = -1.0 if inverse else 1.0
    rows = []
    for deg in angles_deg:
        s, c = math.sin(math.radians(sign * deg)), math.cos(math.radians(sign * deg))
        rows.append([[c, s, 0.0], [-s, c, 0.0]])
    theta = torch.tensor(rows, dtype=images.dtype, device=images.device)
    grid = F.affine_grid(theta, list(images.shape), align_corners=False)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class QNet(nn.Module):
    def __init__(self, kind, angles_deg, qmap_downsample, input_downsample):
        super().__init__()
        self.angles = angles_deg
        self.f, self.k = qmap_downsample, input_downsample
        self.padded = padded_side(SIDE // self.k, self.f // self.k)
        self.rgb_trunk = trunk(kind, 3)
        self.dsf_trunk = trunk(kind, 3)
        self.head_norm = ConvNorm(64, 64, 1, 1)
        self.head_hidden = nn.Conv2d(64, HEAD_WIDTH, 1)
        self.head_out = nn.Conv2d(HEAD_WIDTH, 1, 1)
        nn.init.zeros_(self.head_out.weight)
        nn.init.zeros_(self.head_out.bias)

    def prepare(self, states):
        """Average-pooled by input_downsample and zero-padded: what is rotated."""
        x = F.avg_pool2d(states, self.k, self.k) if self.k > 1 else states
        pad = (self.padded - SIDE // self.k) // 2
        return F.pad(x, (pad, pad, pad, pad))

    def forward_prepared(self, x, angles):
        h = SIDE // self.k
        pad = (self.padded - h) // 2
        x = rotate(x, angles, False)
        features = self.rgb_trunk(x[:, :3]) + self.dsf_trunk(x[:, 3:])
        features = rotate(features, angles, True)
        q = self.head_out(F.relu(self.head_hidden(self.head_norm(features))))
        f = self.f // self.k
        up, side, offset = self.padded // f, h // f, pad // f
        q = F.interpolate(q, size=(up, up), mode="bilinear", align_corners=False)
        return q[:, :, offset:offset + side, offset:offset + side].squeeze(1)

    def forward_pairs(self, states, rotations):
        return self.forward_prepared(self.prepare(states), [self.angles[r] for r in rotations])

    def forward_all(self, states):
        # Pooled and padded once per state, then copied per rotation (as ours does).
        b, r = states.shape[0], len(self.angles)
        repeated = self.prepare(states).repeat_interleave(r, 0)
        maps = self.forward_prepared(repeated, self.angles * b)
        a = SIDE // self.f
        return maps.reshape(b, r, a, a)


def argmax_valid(q, valid):
    b = q.shape[0]
    flat = q.masked_fill(~valid, float("-inf")).reshape(b, -1)
    best = flat.argmax(1)
    cells = q.shape[2] * q.shape[3]
    return [(int(i) // cells, int(i) % cells) for i in best]


def learn(online, target, optimiser, batch):
    states, next_states, rotations, cells, rewards, valid_next, occupied, weights = batch
    b = states.shape[0]
    with torch.no_grad():
        choices = argmax_valid(online.forward_all(next_states), valid_next)
        maps = target.forward_pairs(next_states, [c[0] for c in choices])
        index = torch.tensor([c[1] for c in choices]).unsqueeze(1)
        values = maps.reshape(b, -1).gather(1, index).squeeze(1)
    targets = rewards + GAMMA * values
    optimiser.zero_grad()
    q = online.forward_pairs(states, rotations).reshape(b, -1)
    index = torch.tensor(cells).unsqueeze(1)
    action = torch.zeros_like(q).scatter(1, index, 1.0).bool()
    free = ~occupied.reshape(b, -1)
    cell_weights = action.float() + (free & ~action).float() * BACKGROUND_WEIGHT
    label = torch.zeros_like(q).scatter(1, index, targets.unsqueeze(1))
    per_pixel = F.huber_loss(q, label, reduction="none", delta=HUBER_DELTA)
    loss = ((per_pixel * cell_weights).sum(1) * weights).mean()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(online.parameters(), MAX_GRAD_NORM)
    optimiser.step()
    with torch.no_grad():
        td = targets - q.gather(1, index).squeeze(1)
    return float(loss.detach()), td


def time_model(kind, input_downsample, args):
    torch.manual_seed(0)
    angles = [360.0 * i / args.rotations for i in range(args.rotations)]
    online = QNet(kind, angles, 4, input_downsample)
    target = QNet(kind, angles, 4, input_downsample)
    target.load_state_dict(online.state_dict())
    optimiser = torch.optim.Adam(online.parameters(), lr=LEARNING_RATE)
    a = SIDE // 4
    gen = torch.Generator().manual_seed(1)
    b = args.batch
    batch = (
        torch.rand(b, 6, SIDE, SIDE, generator=gen),
        torch.rand(b, 6, SIDE, SIDE, generator=gen),
        [3 % args.rotations] * b,
        [25 * a + 25] * b,
        torch.full((b,), 0.25),
        torch.rand(b, args.rotations, a, a, generator=gen) > 0.5,
        torch.rand(b, a, a, generator=gen) > 0.7,
        torch.ones(b),
    )
    state = torch.rand(1, 6, SIDE, SIDE, generator=gen)
    valid = torch.rand(1, args.rotations, a, a, generator=gen) > 0.5
    select, learned = [], []
    for rep in range(args.reps + 1):
        started = time.perf_counter()
        with torch.no_grad():
            argmax_valid(online.forward_all(state), valid)
        s = (time.perf_counter() - started) * 1e3
        started = time.perf_counter()
        learn(online, target, optimiser, batch)
        l_ms = (time.perf_counter() - started) * 1e3
        if rep > 0:  # the first repetition warms up, as in `fa-ddqn bench`
            select.append(s)
            learned.append(l_ms)
    return statistics.median(select), statistics.median(learned)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=0, help="0: PyTorch's default")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--rotations", type=int, default=16)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"PyTorch {torch.__version__} eager, {torch.get_num_threads()} threads, "
          f"{args.rotations} rotations, batch {args.batch}, median of {args.reps} reps")
    print("| trunk | input | Q-map | select (ms) | learn (ms) | iteration (ms) |")
    print("|---|---|---|---|---|---|")
    for kind, k in [("small", 2), ("small-wide", 2), ("small", 1)]:
        s, l_ms = time_model(kind, k, args)
        print(f"| {kind} | {SIDE // k}² | {SIDE // 4}² | {s:.0f} | {l_ms:.0f} | {s + l_ms:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
