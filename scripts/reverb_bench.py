"""DeepMind Reverb's figures for the paths that `fa-ddqn replay bench` measures, so that the two
can be quoted side by side (`scripts/bench-vs-reverb.sh` runs both, one after the other).

Same work as the Rust bench: transitions with the same payload as ours (two 224x224
observations of RGB u8, depth f16, S u8, F u8 and a packed occupancy mask; 715,008 bytes, random
content), a prioritized table of 256 items (FIFO eviction, alpha 0.6) filled before timing so
that every timed insert evicts, then inserts, sampled batches of 8 and priority updates with 64
and 256 keys per call. The client runs in a separate process (as the training roles are placed)
and, for comparison, as a thread of the server's process. Only Reverb's public Python API is
used: `TrajectoryWriter` inserts, `Client.sample` and `TrajectoryDataset` (Reverb's recommended
sampling path, prefetching with `max_in_flight_samples_per_worker`), `Client.mutate_priorities`.

    .deps/reverb/bin/python scripts/reverb_bench.py [--transitions 1000] [--priority-updates 500000]

Prints one row per path: name, operations per second, MB/s of payload.
"""

import argparse
import multiprocessing
import os
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

TABLE = "bench"
CAPACITY = 256
WARM_UP = 512
BATCH = 8
UPDATE_BATCHES = (64, 256)


def transition(side, seed=0):
    import numpy as np

    rng = np.random.default_rng(seed)
    n = side * side

    def observation():
        return {
            "rgb": rng.integers(0, 256, (side, side, 3), dtype=np.uint8),
            "depth_f16": (rng.random((side, side)) * 0.1).astype(np.float16),
            "similarity": rng.integers(0, 256, (side, side), dtype=np.uint8),
            "fixture": rng.integers(0, 256, (side, side), dtype=np.uint8),
            "occupancy": rng.integers(0, 256, ((n + 7) // 8,), dtype=np.uint8),
        }

    state = observation()
    return {
        "state": state,
        "next_state": {k: v.copy() for k, v in state.items()},
        "action": np.array([1, 2, 3], dtype=np.int32),
        "reward": np.float32(0.25),
        "terminal": np.bool_(False),
    }


def payload_bytes(t):
    return sum(t[o][k].nbytes for o in ("state", "next_state") for k in t[o])


def start_server(side):
    import reverb
    import tensorflow as tf

    signature = tf.nest.map_structure(
        lambda x: tf.TensorSpec(x.shape, tf.as_dtype(x.dtype)), transition(side)
    )
    table = reverb.Table(
        name=TABLE,
        sampler=reverb.selectors.Prioritized(0.6),
        remover=reverb.selectors.Fifo(),
        max_size=CAPACITY,
        rate_limiter=reverb.rate_limiters.MinSize(1),
        signature=signature,
    )
    return reverb.Server(tables=[table], port=None)


def row(name, ops, seconds, item_bytes=None):
    per_s = ops / seconds
    mb = f"{per_s * item_bytes / 1e6:.0f}" if item_bytes else "-"
    return f"{name:<58} {per_s:>14.0f} {mb:>10}"


def measure(address, settings, placement):
    """Every path once against the server at `address`; the rows."""
    import reverb
    import tensorflow as tf

    client = reverb.Client(address)
    t = transition(settings.side)
    item = payload_bytes(t)
    rows = []

    with client.trajectory_writer(num_keep_alive_refs=1) as writer:

        def insert(count):
            for i in range(count):
                writer.append(t)
                writer.create_item(
                    TABLE, 1.0, tf.nest.map_structure(lambda c: c[-1], writer.history)
                )
                # Keep few items unconfirmed (Reverb warns, and buffers, beyond about 50)
                # without waiting for each one.
                if i % 16 == 15:
                    writer.flush(block_until_num_items=16)
            writer.flush()

        insert(WARM_UP)
        started = time.perf_counter()
        insert(settings.transitions)
        rows.append(row(f"Reverb insert (TrajectoryWriter, {placement})",
                        settings.transitions, time.perf_counter() - started, item))

    batches = max(settings.transitions // BATCH, 1)
    started = time.perf_counter()
    sampled = 0
    for _ in range(batches):
        sampled += len(list(client.sample(TABLE, num_samples=BATCH, emit_timesteps=False)))
    rows.append(row(f"Reverb sample (Client.sample, batches of {BATCH}, {placement})",
                    sampled, time.perf_counter() - started, item))

    dataset = reverb.TrajectoryDataset.from_table_signature(
        server_address=address, table=TABLE, max_in_flight_samples_per_worker=2 * BATCH
    ).batch(BATCH)
    iterator = iter(dataset)
    next(iterator)  # the pipeline's start-up is not timed
    started = time.perf_counter()
    sampled = 0
    for _ in range(batches):
        sampled += int(next(iterator).info.key.shape[0])
    rows.append(row(f"Reverb sample (TrajectoryDataset, batches of {BATCH}, {placement})",
                    sampled, time.perf_counter() - started, item))

    keys = set()
    for sample in client.sample(TABLE, num_samples=4 * CAPACITY, emit_timesteps=False):
        keys.add(int(sample.info.key))
    keys = sorted(keys)
    import numpy as np

    rng = np.random.default_rng(2)
    for per_call in UPDATE_BATCHES:
        calls = max(settings.priority_updates // per_call, 1)
        requests = [
            {keys[(c * per_call + i) % len(keys)]: float(rng.random() + 0.01)
             for i in range(per_call)}
            for c in range(calls)
        ]
        started = time.perf_counter()
        updated = 0
        for updates in requests:
            client.mutate_priorities(TABLE, updates=updates)
            updated += len(updates)
        rows.append(row(f"Reverb priority updates ({per_call} per call, {placement})",
                        updated, time.perf_counter() - started))
    return rows


def separate_process(address, settings, queue):
    queue.put(measure(address, settings, "separate process"))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--transitions", type=int, default=1000)
    parser.add_argument("--priority-updates", type=int, default=500_000)
    parser.add_argument("--side", type=int, default=224)
    parser.add_argument("--in-process-only", action="store_true")
    settings = parser.parse_args()

    server = start_server(settings.side)
    address = f"localhost:{server.port}"
    print(f"transition payload: {payload_bytes(transition(settings.side))} bytes")
    print(f"{'path':<58} {'ops/s':>14} {'MB/s':>10}")
    for line in measure(address, settings, "in-process"):
        print(line, flush=True)
    if not settings.in_process_only:
        context = multiprocessing.get_context("spawn")
        queue = context.Queue()
        child = context.Process(target=separate_process, args=(address, settings, queue))
        child.start()
        rows = queue.get()
        child.join()
        if child.exitcode != 0:
            raise SystemExit(f"the client process failed (exit code {child.exitcode})")
        for line in rows:
            print(line, flush=True)
    server.stop()


if __name__ == "__main__":
    main()
