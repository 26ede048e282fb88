"""Per-window training summaries of a released run's tensorboard logs (train files only)."""
import glob, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
import numpy as np
run, win = sys.argv[1], int(float(sys.argv[2])) if len(sys.argv) > 2 else 100000
vals = {}
for f in sorted(glob.glob(f"{run}/tb/**/events.out.tfevents*", recursive=True)):
    if "__test_" in f: continue
    ea = EventAccumulator(f, size_guidance={"scalars": 0}); ea.Reload()
    for tag in ea.Tags()["scalars"]:
        for e in ea.Scalars(tag): vals.setdefault(tag, {})[e.step] = e.value
ent = vals.get("train-losses/ppo_loss/entropy") or vals.get("train-losses/advisor_loss/entropy_loss")
rew, suc = vals["train-metrics/reward"], vals["train-metrics/success"]
top = max(ent)
for lo in range(0, top, win):
    e = [v for s, v in ent.items() if lo < s <= lo + win]
    r = [v for s, v in rew.items() if lo < s <= lo + win]
    c = [v for s, v in suc.items() if lo < s <= lo + win]
    print(lo // 1000, "entropy %.3f" % -np.mean(e) if e else "", "logged reward sum %.3f" % np.sum(r), "intervals with success", sum(x > 0 for x in c), "of", len(c))
