"""coopnav-advisor: the imitation gap on limited-visibility Cooperative Navigation and grid tasks."""

__version__ = "0.1.0"
