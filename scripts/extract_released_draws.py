"""Write ``released_draws.csv``: the released random search's results, one row per run.

    python scripts/extract_released_draws.py ADVISOR_CHECKOUT [--out results/table_a5/released_draws.csv]

ADVISOR_CHECKOUT is a checkout of allenai/advisor (the paper's released code); its
``hp_runs/random_hp_search_runs_<env>.tsv`` files hold the validation rewards of every run of the
search behind Table A.5. Every run is matched to its draw index and checked against the released
hyperparameter stream (``coopnav_advisor.experiments.released.read_released_tsv``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from coopnav_advisor.experiments.released import RELEASED_ENVS, read_released_tsv, write_released_draws


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkout", type=Path, help="a checkout of allenai/advisor")
    parser.add_argument("--out", type=Path, default=Path("results/table_a5/released_draws.csv"))
    args = parser.parse_args()
    runs = []
    for task, env in RELEASED_ENVS.items():
        path = args.checkout / "hp_runs" / f"random_hp_search_runs_{env}.tsv"
        if not path.is_file():
            parser.error(f"{path} not found: is {args.checkout} a checkout of allenai/advisor?")
        runs += read_released_tsv(path)
        print(f"{task}: {env}, {sum(r.task == task for r in runs)} runs")
    print(f"wrote {write_released_draws(runs, args.out)}")


if __name__ == "__main__":
    main()
