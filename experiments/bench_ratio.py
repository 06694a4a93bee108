"""Per round of `fa-ddqn replay bench` output files: the separate-process sample rows and the
learner path's share of its own round's stream row (issue #16's 80 %)."""
import re
import sys

ROWS = {
    "stream": "gRPC sample (stream, batches of 8, 2 ahead, separate process)",
    "on demand": "gRPC sample (on demand, batches of 8, 2 credits ahead, separate process)",
    "unary": "gRPC sample (batches of 8, separate process)",
    "learner 1": "learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process)",
    "learner 2": "learner sampling path (batches of 8, 2 batches ahead, into tensors, separate process)",
    "float 1": "learner sampling path + float input (batches of 8, 1 batch ahead, separate process)",
}
# The names before commit r37 (the on-demand row was labelled "1 credit ahead" while it kept
# two; the learner row had one batch ahead).
OLD = {
    "on demand": "gRPC sample (on demand, batches of 8, 1 credit ahead, separate process)",
    "learner 1": "learner sampling path (batches of 8, prefetch, into tensors, separate process)",
    "float 1": "learner sampling path + float input (batches of 8, prefetch, separate process)",
}
print(f"{'file':32} " + " ".join(f"{k:>10}" for k in ROWS) + "  learner 1/stream  learner 2/stream")
for path in sys.argv[1:]:
    mb = {}
    for line in open(path):
        for key, name in ROWS.items():
            if line.startswith(name) or line.startswith(OLD.get(key, "-")):
                mb[key] = float(line[len(name):].split()[1])
    for key in ROWS:
        mb.setdefault(key, float("nan"))
    print(f"{path:32} " + " ".join(f"{mb[k]:>10.0f}" for k in ROWS)
          + f"  {100 * mb['learner 1'] / mb['stream']:>15.0f}%  {100 * mb['learner 2'] / mb['stream']:>15.0f}%")
