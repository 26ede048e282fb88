"""Make a trained full-visibility run the shipped teacher (a maintainer's tool).

    python -m coopnav_advisor.teachers.ship RUN_DIR --command "coopnav-train ..." [--episodes 1000]

Evaluates the run's actor under the paper's protocol (original physics, paper reward, full
visibility, stochastic Gumbel-softmax actions) and writes it as package data: a state_dict and
a card with the command that trained it, its seed, its steps and that evaluation.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from coopnav_advisor.actors import load_actor, save_actor
from coopnav_advisor.envs.core import observation_dim
from coopnav_advisor.evaluation import evaluate
from coopnav_advisor.teachers import shipped_teacher_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--command", required=True, help="the exact command that trained the run")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2021, help="evaluation seed (not the training seed)")
    parser.add_argument("--out", type=Path, default=None, help="default: the package's teacher file")
    args = parser.parse_args(argv)

    config = json.loads((args.run_dir / "config.json").read_text())
    if float(config["visibility"]) != math.inf:
        parser.error(f"a teacher must be trained with full visibility, this run used {config['visibility']}")
    actor = load_actor(args.run_dir / "actor.pt", obs_dim=observation_dim(int(config.get("N", 3))))
    run_card = json.loads((args.run_dir / "actor.json").read_text())
    result = evaluate(actor, math.inf, episodes=args.episodes, seed=args.seed, stochastic=True)
    deterministic = evaluate(actor, math.inf, episodes=args.episodes, seed=args.seed, stochastic=False)
    out = args.out or shipped_teacher_path()
    save_actor(out, actor, {
        "command": args.command,
        "seed": config["seed"],
        "steps": run_card["step"],
        "config": config,
        "evaluation": result,
        "evaluation_deterministic": deterministic,
        "evaluation_protocol": (f"coopnav_advisor.evaluation.evaluate, physics='mpe', reward='paper', "
                                f"visibility=inf, {args.episodes} episodes, seed {args.seed}, "
                                "stochastic Gumbel-softmax actions"),
    })
    print(f"teacher written to {out}: return {result['return_mean']:.1f} ± {result['return_std']:.1f} "
          f"(deterministic {deterministic['return_mean']:.1f}) over {args.episodes} episodes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
