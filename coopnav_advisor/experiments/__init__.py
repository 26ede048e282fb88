"""Many runs at once: sweeps (specs, random search, grids), executors, statistics, reports.

``experiments/`` sits on top of the library: it drives the trainers (``coopnav_advisor.ppo.train``
for the grid tasks, ``coopnav_advisor.maddpg.train`` for CoopNav) through their public functions
and never the other way round. The command is ``advisor-sweep run|status|report``.
"""
