"""TorchRL (and PettingZoo) faces of the battle of :mod:`uavswarm.scenario`, and rendering.

:class:`SwarmEnv` is the batched TorchRL multi-agent environment every trainer uses
(contract in ``docs/interfaces.md``, rules and numbers in ``docs/environment.md``);
:func:`retain_freed_memory` is the glibc setting that keeps its large steps free of page faults.
"""

from uavswarm.envs.swarm_env import ATTACK_ACTION_DIM, DETECT_ACTION_DIM, EPISODE_KEYS, GROUPS, SwarmEnv

__all__ = ["SwarmEnv", "GROUPS", "EPISODE_KEYS", "DETECT_ACTION_DIM", "ATTACK_ACTION_DIM"]

from uavswarm.envs.render import EpisodeRecorder, record_episode, render_battle, save_gif, write_event_log  # noqa: E402
from uavswarm.envs.pettingzoo_env import SwarmParallelEnv  # noqa: E402
from uavswarm.envs.memory import retain_freed_memory  # noqa: E402

__all__ += ["SwarmParallelEnv", "render_battle", "EpisodeRecorder", "record_episode", "save_gif", "write_event_log",
            "retain_freed_memory"]
