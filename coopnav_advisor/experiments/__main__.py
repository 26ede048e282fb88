"""``python -m coopnav_advisor.experiments`` is ``advisor-sweep``."""

import sys

from coopnav_advisor.experiments.cli import main

sys.exit(main())
