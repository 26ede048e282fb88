"""CoopNav environments: the batched numpy core and its PettingZoo views; grid tasks in grid/."""

from coopnav_advisor.envs import coopnav_v0
from coopnav_advisor.envs.core import BatchedCoopNav, CoopNavConfig, observation_dim

__all__ = ["coopnav_v0", "BatchedCoopNav", "CoopNavConfig", "observation_dim"]


def _register() -> None:
    """Make ``pettingzoo.make("parallel", "coopnav_advisor/CoopNav-v0")`` work where supported."""
    try:
        from pettingzoo import register
    except ImportError:  # PettingZoo without a registry (< 1.25)
        return
    from pettingzoo import aec_registry, parallel_registry

    env_id = "coopnav_advisor/CoopNav-v0"
    if env_id not in parallel_registry:
        register("parallel", env_id, entry_point="coopnav_advisor.envs.coopnav_v0:parallel_env")
    if env_id not in aec_registry:
        register("aec", env_id, entry_point="coopnav_advisor.envs.coopnav_v0:env")


_register()
