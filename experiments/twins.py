#!/usr/bin/env python3
"""Reads an evaluation's steps.csv (`fa-ddqn eval --out DIR`) and tells, per policy, how
the decoy layout's episodes went: when Algorithm 1 first told the anchored fixture from its
decoy twin (their likelihoods differ after the step), how the episodes that failed ended,
and what the policy did on the step after the twins were told apart.

    experiments/twins.py DIR/steps.csv [LAYOUT] [SET]

LAYOUT defaults to "1 fixture + 1 decoy"; SET (the steps.csv `set` column: "Known Fixture",
"Novel Fixture" or a scene file's name) keeps one set where a layout occurs in several
("1 fixture" is in both of Table I's); default all. A step "used the fixture" when Algorithm 1
counted the fixture in the way of the acted-on object and the fixture held (the target
pushed against it), "moved the decoy" when the decoy moved by at least δ, "head on" when
the finger met the fixture itself first.
"""
import collections
import csv
import sys


def number(cell):
    """The first likelihood of a `;`-joined cell, or None where the role has no mask."""
    return float(cell.split(";")[0]) if cell else None


def episodes(path, layout, only_set=None):
    by_episode = collections.OrderedDict()
    for row in csv.DictReader(open(path)):
        if row["layout"] != layout or only_set not in (None, row["set"]):
            continue
        key = (row["system"], row["checkpoint"], row["set"], row["trial"], row["episode"])
        by_episode.setdefault(key, []).append(row)
    return by_episode


def main(path, layout="1 fixture + 1 decoy", only_set=None):
    policies = collections.OrderedDict()
    for (system, checkpoint, *_), steps in episodes(path, layout, only_set).items():
        p = policies.setdefault((system, checkpoint), collections.Counter())
        end = steps[-1]["end"]
        success = end == "grasp-success"
        p["episodes"] += 1
        p["success"] += success
        apart = None
        for i, s in enumerate(steps):
            f, d = number(s["fixture_f"]), number(s["decoy_f"])
            if f is not None and d is not None and f != d:
                apart = i
                break
        outcome = "ok" if success else "fail"
        if apart is None:
            p[f"{outcome}:never-apart"] += 1
        else:
            p[f"{outcome}:apart"] += 1
            p["apart-step-sum"] += apart + 1
            p["apart-n"] += 1
            first = steps[apart]
            how = "decoy-slid" if "decoy" in first["moved"].split(";") else "fixture-held"
            p[f"apart-by:{how}"] += 1
            # The step after the twins were told apart.
            if apart + 1 < len(steps):
                n = steps[apart + 1]
                if n["end"] == "grasp-success":
                    nxt = "grasped"
                elif "fixture" in n["in_way"].split(";"):
                    nxt = "used-fixture"
                elif "decoy" in n["moved"].split(";"):
                    nxt = "moved-decoy"
                else:
                    nxt = "other:" + n["acted_on"]
                p[f"next:{nxt}"] += 1
        if not success:
            p[f"end:{end}"] += 1
        decoy_before = None
        for s in steps:
            p["steps"] += 1
            p["decoy-moved-steps"] += "decoy" in s["moved"].split(";")
            p["fixture-used-steps"] += "fixture" in s["in_way"].split(";")
            # Where the steps of the failed episodes went.
            if not success:
                p["fail-steps"] += 1
                p["fail:head-on-fixture"] += s["acted_on"] == "fixture"
                p["fail:decoy-at-0-moved"] += decoy_before == 0.0 and "decoy" in s["moved"].split(";")
                p["fail:against-fixture"] += "fixture" in s["in_way"].split(";")
                p["fail:refused"] += s["acted_on"] == "refused"
            decoy_before = number(s["decoy_f"])
    for (system, checkpoint), p in policies.items():
        name = checkpoint.split("/")[-2] if "/" in checkpoint else system
        n = p["episodes"]
        print(f"== {name} ({system}): {p['success']}/{n} = {100 * p['success'] / max(n, 1):.1f} %"
              f" on {layout!r}{'' if only_set is None else f' ({only_set})'}; mean steps {p['steps'] / max(n, 1):.2f}")
        print(f"   apart before the end: ok {p['ok:apart']}, fail {p['fail:apart']};"
              f" never apart: ok {p['ok:never-apart']}, fail {p['fail:never-apart']};"
              f" first apart at step {p['apart-step-sum'] / max(p['apart-n'], 1):.2f} on average"
              f" (decoy slid {p['apart-by:decoy-slid']}, fixture held {p['apart-by:fixture-held']})")
        nexts = {k[5:]: v for k, v in p.items() if k.startswith("next:")}
        ends = {k[4:]: v for k, v in p.items() if k.startswith("end:")}
        print(f"   step after apart: {dict(sorted(nexts.items()))}")
        print(f"   failed episodes end: {dict(sorted(ends.items()))}")
        print(f"   steps moving the decoy {p['decoy-moved-steps']}, using the fixture"
              f" {p['fixture-used-steps']} (of {p['steps']})")
        f = max(p["fail-steps"], 1)
        print(f"   failed episodes' {p['fail-steps']} steps: pushed the fixture head on"
              f" {p['fail:head-on-fixture']} ({100 * p['fail:head-on-fixture'] / f:.0f} %),"
              f" moved the decoy already at 0 {p['fail:decoy-at-0-moved']}"
              f" ({100 * p['fail:decoy-at-0-moved'] / f:.0f} %), target against the fixture"
              f" without a grasp {p['fail:against-fixture']}, refused {p['fail:refused']}")


if __name__ == "__main__":
    main(*sys.argv[1:])
