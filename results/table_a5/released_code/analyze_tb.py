#!/usr/bin/env python
"""Dump all tensorboard scalars of a run dir to scalars.csv (tag, step, value) and
print per-window means of the main training curves.

Usage: $RELEASED_ROOT/venv/bin/python analyze_tb.py RUN_OUTDIR [WINDOW=200000] [TOTAL=1000000]
"""
import glob
import os
import sys

import pandas as pd
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

outdir = sys.argv[1]
window = int(float(sys.argv[2])) if len(sys.argv) > 2 else 200000
total = int(float(sys.argv[3])) if len(sys.argv) > 3 else 1000000

rows = []
for f in sorted(glob.glob(os.path.join(outdir, "tb", "**", "events.out.tfevents*"), recursive=True)):
    if "__test_" in os.path.basename(f) or "test" in os.path.basename(f).split(".")[-1]:
        src = "test"
    else:
        src = "train"
    ea = EventAccumulator(f, size_guidance={"scalars": 0})
    ea.Reload()
    for tag in ea.Tags()["scalars"]:
        for e in ea.Scalars(tag):
            rows.append(dict(tag=tag, step=e.step, value=e.value, source=src, file=os.path.basename(f)))

df = pd.DataFrame(rows)
df[["tag", "step", "value"]].to_csv(os.path.join(outdir, "scalars.csv"), index=False)
print(f"wrote {len(df)} rows to {os.path.join(outdir, 'scalars.csv')}")
print("scalar tags (source, #points):")
for (src, tag), g in df.groupby(["source", "tag"]):
    print(f"  [{src}] {tag}: {len(g)}")

tr = df[df.source == "train"]
wanted = {
    "train episode reward": "train-metrics/reward",
    "train episode success": "train-metrics/success",
    "train episode length": "train-metrics/ep_length",
    "policy entropy (= -entropy_loss)": "train-losses/advisor_loss/entropy_loss",
    "policy entropy, PPO alone (= -ppo_loss/entropy)": "train-losses/ppo_loss/entropy",
    "ADVISOR weight mean (weight on main-policy imitation CE)": "train-losses/advisor_loss/weight",
    "fraction of non-zero ADVISOR weights": "train-losses/advisor_loss/non_zero_weight",
    "weighted main-policy imitation CE loss": "train-losses/advisor_loss/weighted_main_expert_ce_loss",
    "aux-actor imitation CE loss": "train-losses/advisor_loss/aux_expert_ce_loss",
    "weighted PPO action loss": "train-losses/advisor_loss/weighted_action_loss",
    "value loss": "train-losses/advisor_loss/value_loss",
    "total loss": "train-losses/advisor_loss/total_loss",
}
edges = list(range(0, total + 1, window))
print("\nwindow means (steps in (lo, hi]; last window also includes steps > total):")
hdr = "quantity".ljust(58) + "".join(f"{lo//1000}-{hi//1000}k".rjust(12) for lo, hi in zip(edges[:-1], edges[1:]))
print(hdr)
for name, tag in wanted.items():
    g = tr[tr.tag == tag]
    if len(g) == 0:
        print(name.ljust(58) + "  (tag not logged)")
        continue
    vals = []
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        last = i == len(edges) - 2
        m = (g.step > lo) & ((g.step <= hi) | last)
        v = g[m].value
        if "entropy" in name and "policy entropy" in name:
            v = -v
        vals.append(f"{v.mean():.4f}(n={len(v)})" if len(v) else "nan")
        if tag == "train-metrics/success":  # with rare successes, how many logging points had one
            vals[-1] = f"{int((v > 0).sum())} of {len(v)} > 0"
    print(name.ljust(58) + "".join(x.rjust(12) if len(x) <= 12 else " " + x for x in vals))
