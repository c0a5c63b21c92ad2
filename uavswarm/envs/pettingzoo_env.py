"""The battle as a PettingZoo ``ParallelEnv``: one battle, one dict entry per red UAV.

:class:`SwarmParallelEnv` is the PettingZoo face of :class:`~uavswarm.envs.SwarmEnv` for users
of PettingZoo/gymnasium tooling (e.g. other MARL libraries, or
``torchrl.envs.PettingZooWrapper``). It is not a second simulation: it drives a
``SwarmEnv(num_envs=1)`` and converts between its nested tensordicts and PettingZoo's
per-agent dicts of numpy arrays. Agents are ``detect_0..detect_3`` and ``attack_0..attack_2``
(the env's ``group_map``); observation, action and global-state spaces are gymnasium ``Box``
spaces built from the env's specs. A UAV destroyed in a step is reported once with
``terminated=True`` and then leaves :attr:`~SwarmParallelEnv.agents`; when the battle ends,
every remaining UAV is terminated (battle won or lost) or truncated (episode length reached).
With ``record_events=True`` every agent's ``infos`` also holds the step's event record of the
battle as a list of readable dicts (:func:`uavswarm.scenario.describe_events`).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from pettingzoo.utils.env import ParallelEnv
from tensordict import TensorDict
from torchrl.data import Bounded

from uavswarm.config import ConfigError
from uavswarm.envs.render import BattleRenderer
from uavswarm.envs.swarm_env import EPISODE_KEYS, GROUPS, SwarmEnv
from uavswarm.scenario import BattleState, ScenarioConfig, describe_events

__all__ = ["SwarmParallelEnv"]


def _box(spec, shape: tuple[int, ...]) -> gymnasium.spaces.Box:
    """A float32 Box of ``shape`` from a TorchRL leaf spec (bounded or unbounded)."""
    if isinstance(spec, Bounded):
        low = float(spec.space.low.min())
        high = float(spec.space.high.max())
    else:
        low, high = -np.inf, np.inf
    return gymnasium.spaces.Box(low=low, high=high, shape=shape, dtype=np.float32)


class SwarmParallelEnv(ParallelEnv):
    """One battle of :class:`~uavswarm.envs.SwarmEnv` behind PettingZoo's ``ParallelEnv`` API.

    Per agent: observation ``float32 (OBS_DIM,)`` (§3.3.1, as in ``SwarmEnv``), action
    ``float32`` in ``[-1, 1]`` — ``(2,)`` for detect UAVs (turn rate, acceleration) and ``(8,)``
    for attack UAVs (plus the six target logits, argmax, "hold fire" first) — and the UAV's own
    reward. ``infos[agent]`` holds ``{"alive": bool}`` and, flat beside it, the running battle
    outcome under the names of :data:`~uavswarm.envs.swarm_env.EPISODE_KEYS` (``win``,
    ``return``, ...); with ``record_events``, also ``"events"``: the list of what happened in
    the battle this step, one dict per event (type, names, numbers and a readable ``text``; the
    same list for every agent; not flat, so leave it off for TorchRL's ``PettingZooWrapper``).
    :meth:`state` is the
    global state for centralized critics (``state_space``). Actions missing for a live agent
    are zeros (fly straight, hold fire); actions for agents that left are ignored.

    Args:
        scenario: a scenario name or :class:`~uavswarm.scenario.ScenarioConfig`.
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns a frame with tracks).
        seed: seed of the underlying env (``reset(seed=...)`` re-seeds).
        device: device of the underlying env.
        env: an existing ``SwarmEnv(num_envs=1)`` to wrap instead of building one (then
            ``scenario``, ``device`` and overrides must be left at their defaults).
        render_size: frame ``(width, height)`` in pixels.
        record_events: pass the battle's event record in ``infos`` (builds the env with
            ``record_events=True``; with ``env=``, that env's setting is used).
        **overrides: :class:`~uavswarm.scenario.ScenarioConfig` fields to change.

    Examples:
        >>> env = SwarmParallelEnv("train-1", seed=0, max_steps=50)
        >>> obs, infos = env.reset(seed=0)
        >>> sorted(obs) == sorted(env.possible_agents), env.action_space("attack_0").shape
        (True, (8,))
        >>> actions = {a: env.action_space(a).sample() for a in env.agents}
        >>> obs, rewards, terminations, truncations, infos = env.step(actions)
        >>> len(rewards)
        7
    """

    metadata = {"render_modes": ["rgb_array"], "name": "uavswarm_v0", "is_parallelizable": True, "render_fps": 8}

    def __init__(
        self,
        scenario: str | ScenarioConfig = "train-1",
        *,
        render_mode: str | None = None,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        env: SwarmEnv | None = None,
        render_size: tuple[int, int] = (640, 640),
        record_events: bool = False,
        **overrides,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode={render_mode!r} is not one of None, 'rgb_array'")
        if env is None:
            env = SwarmEnv(scenario, num_envs=1, device=device, seed=seed, record_events=record_events, **overrides)
        else:
            if not isinstance(env, SwarmEnv) or env.num_envs != 1:
                raise ConfigError(f"env must be a SwarmEnv with num_envs=1, got {env!r}")
            if overrides or scenario != "train-1" or str(device) != "cpu" or record_events:
                raise ConfigError("give either env= or scenario/device/record_events/overrides, not both")
            if seed is not None:
                env.set_seed(seed)
        self.env = env
        self.render_mode = render_mode
        self._render_size = tuple(int(v) for v in render_size)
        self._renderer: BattleRenderer | None = None
        self._agent_slot = {
            agent: (group, i) for group in GROUPS for i, agent in enumerate(env.group_map[group])
        }
        self.possible_agents = [a for group in GROUPS for a in env.group_map[group]]
        self.agents: list[str] = []
        obs_spec = env.observation_spec
        act_spec = env.action_spec
        self.observation_spaces = {}
        self.action_spaces = {}
        for agent, (group, _) in self._agent_slot.items():
            o = obs_spec[group, "observation"]
            a = act_spec[group, "action"]
            self.observation_spaces[agent] = _box(o, (o.shape[-1],))
            self.action_spaces[agent] = _box(a, (a.shape[-1],))
        self.state_space = _box(obs_spec["state"], (obs_spec["state"].shape[-1],))
        self._action_shape = {g: tuple(act_spec[g, "action"].shape) for g in GROUPS}
        self._last: TensorDict | None = None
        self._states: list[BattleState] = []

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """The observation space of ``agent`` (the same object on every call)."""
        self._check_agent(agent)
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """The action space of ``agent`` (the same object on every call)."""
        self._check_agent(agent)
        return self.action_spaces[agent]

    def _check_agent(self, agent: str) -> None:
        if agent not in self._agent_slot:
            raise KeyError(f"unknown agent {agent!r}; agents are {', '.join(self.possible_agents)}")

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start a new battle.

        Args:
            seed: re-seed the underlying env's generator (``None`` continues its stream).
            options: accepted for API compatibility; no options are used.

        Returns:
            ``observations, infos`` keyed by agent.
        """
        if seed is not None:
            self.env.set_seed(int(seed))
        td = self.env.reset()
        self.agents = list(self.possible_agents)
        self._last = td
        self._states = []
        self._keep_state()
        obs = {agent: self._agent_array(td, agent, "observation") for agent in self.agents}
        infos = self._infos(td, self.agents)
        return obs, infos

    def step(self, actions: dict[str, np.ndarray]):
        """Step the battle with one action per live agent.

        Args:
            actions: ``{agent: array}`` in the agent's action space; missing live agents get
                zeros, agents that already left are ignored.

        Returns:
            ``observations, rewards, terminations, truncations, infos``, each keyed by the
            agents that were live before this step.
        """
        if self._last is None or not self.agents:
            raise RuntimeError("step() needs a live battle: call reset() first (the last battle has ended)")
        for agent in actions:
            self._check_agent(agent)
        td = TensorDict(batch_size=self.env.batch_size, device=self.env.device)
        for group in GROUPS:
            action = np.zeros(self._action_shape[group], dtype=np.float32)  # (1, n, dim)
            td.set((group, "action"), torch.from_numpy(action))
        for agent, value in actions.items():
            if agent not in self.agents:
                continue
            group, i = self._agent_slot[agent]
            value = np.asarray(value, dtype=np.float32)
            if value.shape != self.action_spaces[agent].shape:
                raise ValueError(
                    f"action of {agent} has shape {value.shape}, expected {self.action_spaces[agent].shape}"
                )
            if not np.isfinite(value).all():
                raise ValueError(f"action of {agent} holds NaN or infinite values: {value.tolist()}")
            td[group, "action"][0, i] = torch.from_numpy(value).clamp(-1.0, 1.0)
        td = td.to(self.env.device)
        out = self.env.step(td)["next"]
        self._last = out
        self._keep_state()

        live = self.agents
        battle_terminated = bool(out["terminated"].reshape(-1)[0])
        battle_truncated = bool(out["truncated"].reshape(-1)[0]) and not battle_terminated
        observations, rewards, terminations, truncations = {}, {}, {}, {}
        for agent in live:
            alive = bool(self._agent_array(out, agent, "alive").reshape(-1)[0])
            observations[agent] = self._agent_array(out, agent, "observation")
            rewards[agent] = float(self._agent_array(out, agent, "reward").reshape(-1)[0])
            terminations[agent] = battle_terminated or not alive
            truncations[agent] = battle_truncated and alive
        infos = self._infos(out, live)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state ``float32 (STATE_DIM,)`` of the battle (everything, for critics)."""
        if self._last is None:
            raise RuntimeError("state() needs reset() first")
        return self._last["state"][0].detach().cpu().numpy().astype(np.float32)

    def render(self) -> np.ndarray | None:
        """The RGB frame ``(H, W, 3)`` uint8 of the battle with the tracks so far.

        Returns ``None`` with a warning when ``render_mode`` is ``None``.
        """
        if self.render_mode is None:
            gymnasium.logger.warn("You are calling render() without a render_mode; pass render_mode='rgb_array'.")
            return None
        if not self._states:
            raise RuntimeError("render() needs reset() first")
        if self._renderer is None:
            self._renderer = BattleRenderer(self._render_size)
        info = {"return": float(self._last["episode", "return"].reshape(-1)[0])}
        return self._renderer.render(self._states[-1], self.env.const, history=self._states[:-1], info=info)

    def close(self) -> None:
        """Release the renderer's figure."""
        self._renderer = None

    # ------------------------------------------------------------------ helpers
    def _keep_state(self) -> None:
        # CPU copies of the battle's states, kept (for tracks) only when render() may be asked.
        if self.render_mode is not None:
            self._states.append(self.env.battle_state[0].to("cpu").clone())

    def _agent_array(self, td: TensorDict, agent: str, key: str) -> np.ndarray:
        group, i = self._agent_slot[agent]
        value = td[group, key][0, i]
        if value.dtype == torch.bool:
            return value.detach().cpu().numpy()
        return value.detach().cpu().numpy().astype(np.float32)

    def _infos(self, td: TensorDict, agents: list[str]) -> dict[str, dict[str, Any]]:
        episode = {k: float(td["episode", k].reshape(-1)[0]) for k in EPISODE_KEYS}
        if self.env.record_events:
            episode["events"] = describe_events(td["events"], 0, step=int(self.env.battle_state.step[0]))
        # Flat {name: number} dicts, so TorchRL's PettingZooWrapper can build specs from them
        # (the event list, asked for, is the one entry that is not).
        return {
            agent: {"alive": bool(self._agent_array(td, agent, "alive").reshape(-1)[0]), **episode}
            for agent in agents
        }
