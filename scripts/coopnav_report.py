"""Moved to ``python -m coopnav_advisor.experiments.coopnav_report`` (same arguments); this forwards there."""

import sys

from coopnav_advisor.experiments.coopnav_report import main

if __name__ == "__main__":
    print("note: scripts/coopnav_report.py is now python -m coopnav_advisor.experiments.coopnav_report",
          file=sys.stderr)
    main()
