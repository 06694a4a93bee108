#!/usr/bin/env python3
"""Summarises a run's metrics.csv: per 500-iteration window and scene family, episodes,
grasp success, reward by cause, the acted-on object's role, mean loss and mean Q."""
import csv, sys, collections

def main(path, window=500):
    rows = list(csv.DictReader(open(path)))
    buckets = collections.OrderedDict()
    for r in rows:
        w = int(r["iteration"]) // window
        b = buckets.setdefault(w, collections.Counter())
        b["steps"] += 1
        if r["end"]:
            b["episodes"] += 1
            b["grasps"] += r["grasp_success"] == "true"
        b["cause:" + r.get("reward_cause", "?")] += 1
        b["acted:" + r.get("acted_on", "?")] += 1
        b["reward"] += float(r["reward"])
        if r["loss"]:
            b["loss"] += float(r["loss"]); b["n"] += 1
            b["q"] += float(r["mean_q"])
        b["scenes:" + r["scenes"]] += 1
    print(f"{'iters':>11} {'scenes':>7} {'eps':>4} {'succ%':>6} {'rew/st':>6} {'liker':>5} {'lost':>4} {'tgt%':>5} {'fix%':>5} {'dec%':>5} {'clu%':>5} {'ref%':>5} {'loss':>7} {'meanQ':>6} {'t(s)':>6}")
    for w, b in buckets.items():
        s = b["steps"]
        sc = max((k for k in b if k.startswith("scenes:")), key=lambda k: b[k])[7:]
        last = [r for r in rows if int(r["iteration"]) // window == w][-1]
        print(f"{w*window:>5}-{(w+1)*window:<5} {sc:>7} {float(last['epsilon']):4.2f} "
              f"{100*b['grasps']/max(b['episodes'],1):6.1f} {b['reward']/s:6.3f} {b['cause:likelihood']:5d} {b['cause:target-lost']:4d} "
              f"{100*b['acted:target']/s:5.1f} {100*b['acted:fixture']/s:5.1f} {100*b['acted:decoy']/s:5.1f} {100*b['acted:clutter']/s:5.1f} {100*b['acted:refused']/s:5.1f} "
              f"{b['loss']/max(b['n'],1):7.4f} {b['q']/max(b['n'],1):6.3f} {float(last['elapsed_s']):6.0f}")

if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 500)
