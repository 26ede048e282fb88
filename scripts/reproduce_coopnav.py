"""Moved to ``python -m coopnav_advisor.experiments.coopnav_suite`` (same flags); this forwards there.

The same grid as a sweep spec: ``advisor-sweep run coopnav_advisor/experiments/specs/coopnav_vis1.6.toml --out DIR``.
"""

import sys

from coopnav_advisor.experiments.coopnav_suite import main

if __name__ == "__main__":
    print("note: scripts/reproduce_coopnav.py is now python -m coopnav_advisor.experiments.coopnav_suite",
          file=sys.stderr)
    sys.exit(main())
