"""The battle of paper §3 as pure, batched tensor functions; knows nothing of TorchRL.

:class:`ScenarioConfig` holds every number (:mod:`.config`), :class:`BattleState` the batched
state (:mod:`.state`); :func:`battle_step` composes kinematics, sensing, weapons, blue's
doctrine and rewards into one step (and, when asked, its event record, :mod:`.events`);
:func:`observe` / :func:`global_state` build the observations of §3.3.1. :func:`scripted_policy` is the reference red doctrine used to check
that the battle can be won. :class:`uavswarm.envs.SwarmEnv` is the TorchRL face of all this.
"""

from uavswarm.scenario.config import (
    N_ATTACK,
    N_DETECT,
    N_FIRE_UNITS,
    N_TARGETS,
    N_UAV,
    SCENARIO_NAMES,
    TARGET_NAMES,
    ScenarioConfig,
    layout_set,
    scenario_config,
)
from uavswarm.scenario.events import EVENT_KEYS, describe_events, no_events
from uavswarm.scenario.observe import OBS_DIM, STATE_DIM, global_state, observe, observe_and_state
from uavswarm.scenario.scripted import scripted_policy
from uavswarm.scenario.state import BattleConstants, BattleState, draw_layout, initial_state, sample_layout
from uavswarm.scenario.step import battle_step, n_random, random_layout

__all__ = [
    "N_ATTACK", "N_DETECT", "N_FIRE_UNITS", "N_TARGETS", "N_UAV", "SCENARIO_NAMES", "TARGET_NAMES",
    "ScenarioConfig", "scenario_config", "layout_set", "BattleConstants", "BattleState", "draw_layout",
    "initial_state", "sample_layout", "battle_step", "n_random", "random_layout", "observe", "global_state", "observe_and_state",
    "OBS_DIM", "STATE_DIM", "scripted_policy", "EVENT_KEYS", "describe_events", "no_events",
]
