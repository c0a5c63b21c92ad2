"""The battle of paper §3 as a batched TorchRL multi-agent environment, :class:`SwarmEnv`.

This is the TorchRL face of :mod:`uavswarm.scenario`: it holds the current
:class:`~uavswarm.scenario.BattleState` of ``num_envs`` battles, turns the agents' actions into
one :func:`~uavswarm.scenario.battle_step` and writes observations, rewards and done flags
under TorchRL's multi-agent keys (one key per agent group, as in TorchRL's VMAS wrapper).
Collectors, MADDPG losses and the meta-trainer read it through the contract of
``docs/interfaces.md``; the renderer and the PettingZoo adapter read ``env.battle_state`` and
``env.const``. All randomness (blue's doctrine, weapon outcomes, random layouts) comes from one
``torch.Generator`` on the env's device, so ``set_seed`` makes rollouts reproducible (the same
rollouts as an env built with that ``seed``). Every step checks its input first: a missing,
misshapen or non-finite action is refused with a one-line error before the battle changes. With
``record_events=True`` the output also carries the step's event record under ``"events"``.
"""

from __future__ import annotations

import functools
import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import expand_as_right
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from uavswarm.checkpoint import tensordict_from_plain, tensordict_to_plain
from uavswarm.config import ConfigError
from uavswarm.scenario import (
    N_ATTACK,
    N_DETECT,
    N_TARGETS,
    OBS_DIM,
    STATE_DIM,
    BattleConstants,
    BattleState,
    ScenarioConfig,
    battle_step,
    initial_state,
    n_random,
    observe_and_state,
    scenario_config,
    scripted_policy,
)
from uavswarm.scenario.events import EVENT_KEYS, event_shape, no_events
from uavswarm.scenario.ops import float_mask, stack_last
from uavswarm.scenario.state import state_from_fields

__all__ = ["SwarmEnv", "fused_step", "GROUPS", "EPISODE_KEYS", "DETECT_ACTION_DIM", "ATTACK_ACTION_DIM"]

#: Agent groups and their sizes (§3.1.1).
GROUPS = {"detect": N_DETECT, "attack": N_ATTACK}
#: Per-battle outcomes under ``("episode", name)`` (the inputs of the paper's Table 4).
EPISODE_KEYS = (
    "win", "command_post_destroyed", "airport_destroyed", "radars_destroyed",
    "detect_alive", "attack_alive", "return",
)
#: Action columns: ``(ϖ/ϖ_max, u/u_max)`` for everyone, plus one target logit per
#: :data:`~uavswarm.scenario.TARGET_NAMES` entry for the attack UAVs (argmax; "hold" first).
DETECT_ACTION_DIM = 2
ATTACK_ACTION_DIM = 2 + N_TARGETS


def _episode_stats(state: BattleState) -> torch.Tensor:
    """``(B, 6)`` float32: win, command post, airport, radars destroyed, detect / attack UAVs alive."""
    f32 = torch.float32
    cp = float_mask(state.command_post_destroyed)
    return stack_last(
        (cp, cp, float_mask(state.airport_destroyed), state.radar_destroyed.sum(-1).to(f32),
         state.uav_alive[:, :N_DETECT].sum(-1).to(f32), state.uav_alive[:, N_DETECT:].sum(-1).to(f32))
    )


def _snapshot(state: BattleState, *tensors: torch.Tensor) -> list[tuple[torch.Tensor, int]]:
    """Every tensor of ``state`` and ``tensors`` with its version counter (see :func:`_unchanged`)."""
    fields = state._tensordict._tensordict.values()  # the tensorclass's raw field dict
    return [(t, t._version) for t in (*fields, *tensors)]


def _unchanged(snapshot: list[tuple[torch.Tensor, int]], state: BattleState, *tensors: torch.Tensor) -> bool:
    """Whether no field of ``state`` and none of ``tensors`` was replaced or written in place
    since ``snapshot`` was taken (the snapshot holds the tensors, so identity is exact)."""
    now = (*state._tensordict._tensordict.values(), *tensors)
    return len(now) == len(snapshot) and all(t is t0 and t._version == v for t, (t0, v) in zip(now, snapshot))


def _with_rows(state: BattleState, rows: torch.Tensor, fresh: BattleState) -> BattleState:
    """A copy of ``state`` whose battles ``rows`` (ascending indices) are those of ``fresh``.

    The same as ``state.clone()`` then ``state[mask] = fresh``, in one ``index_copy`` per field
    (one copy of each field instead of two passes, and no boolean-mask lookup per field).
    """
    old, new = state._tensordict._tensordict, fresh._tensordict._tensordict
    fields = {key: value.index_copy(0, rows, new[key]) for key, value in old.items()}
    return state_from_fields(batch_size=state.batch_size, device=state.device, **fields)


def fused_step(
    const: BattleConstants,
    state: BattleState,
    detect_action: torch.Tensor,
    attack_action: torch.Tensor,
    uniforms: torch.Tensor,
    record_events: bool = False,
) -> tuple:
    """Everything of one env step that is pure tensor work: decode actions, step, observe.

    Args:
        const: the battle constants.
        state: the current battle state.
        detect_action: ``(B, 4, 2)``; attack_action: ``(B, 3, 2 + N_TARGETS)`` (target logits, argmax).
        uniforms: ``(B, n_random(const))`` uniforms in ``[0, 1)``.
        record_events: also return the step's event record (else ``None`` in its place).

    Returns:
        ``new_state``, observations ``(B, U, OBS_DIM)``, global state ``(B, STATE_DIM)``, rewards
        ``(B, U)``, ``terminated`` and ``truncated`` ``(B,)``, this step's team return
        ``(B,)`` (Table 2 team terms + mean shaping of the UAVs alive at its start) and the
        episode statistics ``(B, 6)`` (``EPISODE_KEYS`` but ``return``), and the event record
        (a dict of :data:`~uavswarm.scenario.EVENT_KEYS` tensors, or ``None``).

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> out = fused_step(const, initial_state(const, 2), torch.zeros(2, 4, 2), torch.zeros(2, 3, 8),
        ...                  torch.rand(2, n_random(const)))
        >>> out[1].shape, out[7].shape
        (torch.Size([2, 7, 87]), torch.Size([2, 6]))
    """
    turn = torch.cat((detect_action[..., 0], attack_action[..., 0]), -1)  # (B, U)
    accel = torch.cat((detect_action[..., 1], attack_action[..., 1]), -1)  # (B, U)
    target_choice = attack_action[..., 2:].argmax(-1)  # (B, A)
    state, outcome = battle_step(state, const, turn, accel, target_choice, uniforms, record_events=record_events)
    n_alive = outcome["alive_before"].sum(-1).clamp_min(1)
    return_step = outcome["team_reward"] + outcome["shaping"].sum(-1) / n_alive
    return (
        state, *observe_and_state(state, const), outcome["reward"],
        outcome["terminated"], outcome["truncated"], return_step, _episode_stats(state), outcome.get("events"),
    )


class SwarmEnv(EnvBase):
    """``num_envs`` parallel battles of the red UAV swarm against blue's SAM defence.

    Groups ``"detect"`` (4 UAVs) and ``"attack"`` (3 UAVs). Per group, under the group key:
    ``observation`` float32 ``(B, n, OBS_DIM)``, ``alive`` bool ``(B, n, 1)``, ``action``
    float32 in ``[-1, 1]`` (``(B, 4, 2)`` / ``(B, 3, 8)``), ``reward`` float32 ``(B, n, 1)``,
    ``done`` / ``terminated`` bool ``(B, n, 1)`` (the battle's flags, repeated per UAV: a
    destroyed UAV is masked through ``alive``, not ``done``). At the root: ``done``,
    ``terminated``, ``truncated`` ``(B, 1)``, the global ``state`` float32 ``(B, STATE_DIM)``
    and ``("episode", k)`` float32 ``(B, 1)`` for ``k`` in :data:`EPISODE_KEYS`; with
    ``record_events``, ``("events", k)`` for ``k`` in :data:`~uavswarm.scenario.EVENT_KEYS`
    (what happened in the step: shots, radars, SAMs, destructions and their causes).
    Layouts, numbers and rules: ``docs/environment.md``.

    Each step first checks both groups' actions against the action spec: a missing key raises
    ``KeyError``, another shape, dtype or device ``ValueError``, and so does a NaN or an
    infinity anywhere in an action (finite values outside ``[-1, 1]`` are clipped) — each with
    one line naming the group, and nothing of the battle changes. ``SwarmEnv(..., seed=s)``
    and ``env.set_seed(s)`` give the same rollouts.

    Args:
        scenario: a name (``train-1``, ``train-2``, ``test-1``, ``test-2``, ``random``) or a
            :class:`~uavswarm.scenario.ScenarioConfig` (e.g. a task drawn with
            :meth:`ScenarioConfig.sample_task`).
        num_envs: number of parallel battles (the batch size).
        device: where every tensor lives.
        seed: seed of the env's own generator (``None``: a non-deterministic seed); the same
            as calling ``set_seed(seed)`` afterwards.
        record_events: add the per-step event record under ``"events"`` to every output (off
            by default; off, the step computes nothing for it).
        random_blocks: ``k`` splits the battles into ``k`` equal blocks that share their random
            numbers (common random numbers): battle ``i`` of every block starts from the same
            draw at a full reset and gets the same uniforms at every step, so ``k`` policies
            played in the ``k`` blocks from a full reset meet the same battles, and a
            difference in their outcomes is the policies' alone (see :attr:`random_blocks`).
            ``num_envs`` must be a multiple of it; default 1 (every battle its own draws).
        **overrides: :class:`~uavswarm.scenario.ScenarioConfig` fields to change; unknown
            keys, wrong types and out-of-range values raise
            :class:`~uavswarm.config.ConfigError`.

    Examples:
        >>> env = SwarmEnv("train-1", num_envs=8, seed=0, max_steps=120)
        >>> td = env.rollout(5)
        >>> td["next", "attack", "reward"].shape
        torch.Size([8, 5, 3, 1])
        >>> env.group_map["detect"]
        ['detect_0', 'detect_1', 'detect_2', 'detect_3']
        >>> SwarmEnv("train-1", hit_rate=0.9)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: unknown key 'hit_rate' in ScenarioConfig (known: ...)
        >>> bad = env.rand_action(env.reset()); bad["attack", "action"] = torch.zeros(8, 3, 7)
        >>> env.step(bad)
        Traceback (most recent call last):
        ...
        ValueError: SwarmEnv.step: ('attack', 'action') has shape (8, 3, 7), expected (8, 3, 8) (float32 on cpu)
        >>> env = SwarmEnv("train-1", num_envs=2, seed=0, record_events=True)
        >>> env.rollout(3)["next", "events", "shot_target"].shape
        torch.Size([2, 3, 3])
    """

    batch_locked = True

    def __init__(
        self,
        scenario: str | ScenarioConfig = "train-1",
        num_envs: int = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        record_events: bool = False,
        random_blocks: int = 1,
        **overrides,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigError(f"num_envs={num_envs!r} must be a positive int")
        if not isinstance(scenario, (str, ScenarioConfig)):
            raise ConfigError(f"scenario={scenario!r} must be a scenario name or a ScenarioConfig")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ConfigError(f"seed={seed!r} must be an int or None")
        if not isinstance(record_events, bool):
            raise ConfigError(f"record_events={record_events!r} must be a bool")
        cfg = scenario_config(scenario, **overrides)
        super().__init__(batch_size=torch.Size([num_envs]), device=device)
        self.num_envs = num_envs
        self.group_map = {g: [f"{g}_{i}" for i in range(n)] for g, n in GROUPS.items()}
        #: whether every output carries the step's event record under ``"events"``
        self.record_events = record_events
        self._generator = torch.Generator(device=self.device)
        self._random_rows: torch.Tensor | None = None
        self.random_blocks = random_blocks
        self._set_scenario(cfg)
        self._make_specs()
        self._set_seed(seed)
        self._episode_return = torch.zeros(num_envs, device=self.device)
        # (state, obs, gstate, _snapshot of their tensors) of the last output, for partial resets
        self._observed_memo = None
        # {key: (tensor, version)} of every leaf of the last output, and whether the last
        # partial reset output kept the other battles' rows of it (see _reset_proc_data)
        self._last_leaves: dict = {}
        self._kept_leaves: dict | None = None
        # the event record of the last output (partial resets keep the other battles' rows)
        self._last_events: dict | None = None
        # The battles before the first reset are drawn from the seeded generator, which is then
        # put back: built with seed=s, the env's generator is where set_seed(s) puts it, so both
        # reset to the same battles (a random layout would otherwise consume the first draws).
        seeded = self._generator.get_state()
        self.battle_state = self._initial_battles()
        self._generator.set_state(seeded)

    # ------------------------------------------------------------------ common random numbers
    @property
    def random_blocks(self) -> int:
        """How many blocks of battles share their random numbers (1: none do).

        With ``k`` blocks of ``n = num_envs / k`` battles, battle ``c·n + i`` is drawn as battle
        ``i``: the same initial battle at every full reset (``reset()`` of all battles, the
        battles before the first reset, :meth:`set_scenario`) and the same uniforms at every
        step, for every block ``c``. A battle reset on its own (a partial reset) draws afresh,
        so the blocks' battles stay paired until their first end. Settable (a positive
        divisor of ``num_envs``); it takes effect from the next full reset and step.

        Examples:
            >>> env = SwarmEnv("train-1", num_envs=4, seed=0, random_blocks=2)
            >>> def straight(td):  # one deterministic policy in both blocks
            ...     td["detect", "action"] = torch.zeros(4, 4, 2)
            ...     td["attack", "action"] = torch.zeros(4, 3, 8)
            ...     return td
            >>> td = env.rollout(100, straight)
            >>> bool((td[:2]["next", "state"] == td[2:]["next", "state"]).all())
            True
            >>> env.random_blocks = 3
            Traceback (most recent call last):
            ...
            uavswarm.config.ConfigError: random_blocks=3 must be a positive divisor of num_envs=4
        """
        return self._random_blocks

    @random_blocks.setter
    def random_blocks(self, blocks: int) -> None:
        if isinstance(blocks, bool) or not isinstance(blocks, int) or blocks < 1 or self.num_envs % blocks:
            raise ConfigError(f"random_blocks={blocks!r} must be a positive divisor of num_envs={self.num_envs}")
        self._random_blocks = blocks
        n = self.num_envs // blocks
        self._random_rows = None if blocks == 1 else torch.arange(self.num_envs, device=self.device) % n

    def _initial_battles(self) -> BattleState:
        """``initial_state`` of every battle, one draw per battle of a block (:attr:`random_blocks`)."""
        if self._random_rows is None:
            return initial_state(self.const, self.num_envs, self._generator)
        state = initial_state(self.const, self.num_envs // self._random_blocks, self._generator)
        fields = {key: value.index_select(0, self._random_rows) for key, value in state._tensordict._tensordict.items()}
        return state_from_fields(batch_size=torch.Size([self.num_envs]), device=self.device, **fields)

    # ------------------------------------------------------------------ scenario
    @property
    def scenario(self) -> ScenarioConfig:
        """The :class:`~uavswarm.scenario.ScenarioConfig` the battles are fought under."""
        return self._cfg

    def set_scenario(self, scenario: str | ScenarioConfig, **overrides) -> None:
        """Switch to another scenario or task (same specs): every battle restarts under it.

        The battles are re-initialized at once (the old ones are abandoned, not finished);
        call :meth:`reset` (or a collector's ``reset()``) for the first observation.

        Args:
            scenario: a name or a :class:`~uavswarm.scenario.ScenarioConfig`.
            **overrides: fields to change, validated as in the constructor.

        Examples:
            >>> env = SwarmEnv("random", num_envs=4, seed=0)
            >>> task = env.scenario.sample_task(torch.Generator().manual_seed(1))
            >>> env.set_scenario(task); _ = env.reset()
            >>> bool((env.battle_state.command_post_pos == torch.tensor(task.command_post)).all())
            True
        """
        cfg = scenario_config(scenario, **overrides)
        if self.record_events and cfg.sam_max_in_flight != self._cfg.sam_max_in_flight:
            raise ConfigError(
                f"sam_max_in_flight={cfg.sam_max_in_flight} differs from this env's {self._cfg.sam_max_in_flight}, "
                "which sizes its event record: build a new SwarmEnv for it")
        self._set_scenario(cfg)
        self.battle_state = self._initial_battles()
        self._episode_return = torch.zeros(self.num_envs, device=self.device)

    # ------------------------------------------------------------------ battles in flight
    def get_state(self) -> dict:
        """Everything needed to continue the battles in flight exactly: a plain-data snapshot.

        The snapshot holds the battle state (plain tensors, safe for
        ``torch.load(weights_only=True)``), each battle's running return and the env's random
        generator; the scenario is not part of it (restore into an env built on the same
        scenario). Trainers put it into their checkpoints so a resumed run goes on with the
        same battles rather than fresh ones.

        Returns:
            ``{"battle_state": dict, "episode_return": Tensor (num_envs,), "generator": Tensor}``,
            all on CPU and detached from the env (later steps do not change it).

        Examples:
            >>> env = SwarmEnv("train-1", num_envs=2, seed=0)
            >>> _ = env.rollout(5, policy=env.scripted_action)
            >>> snap = env.get_state()
            >>> go_on = lambda td: env.rollout(5, env.scripted_action, auto_reset=False, tensordict=td)
            >>> a = go_on(env.set_state(snap))
            >>> b = go_on(env.set_state(snap))
            >>> bool((a["next", "state"] == b["next", "state"]).all())
            True
        """
        return {
            "battle_state": tensordict_to_plain(self.battle_state.to_tensordict()),
            "episode_return": self._episode_return.detach().cpu().clone(),
            "generator": self._generator.get_state(),
        }

    def set_state(self, state: dict) -> TensorDictBase:
        """Restore a snapshot of :meth:`get_state` (same ``num_envs``; any device).

        (Overrides TorchRL's argument-less ``EnvBase.set_state`` stub, which raises.)

        Args:
            state: the dict :meth:`get_state` returned (possibly after a save/load round trip).

        Returns:
            the observation tensordict of the restored battles, as :meth:`reset` gives it
            (pass it to ``rollout(..., auto_reset=False, tensordict=...)`` to go on).

        Raises:
            ValueError: if the snapshot is malformed, holds another number of battles or a NaN
                or infinite value.
        """
        if not isinstance(state, dict) or set(state) != {"battle_state", "episode_return", "generator"}:
            raise ValueError("set_state needs the dict of SwarmEnv.get_state() "
                             "(keys 'battle_state', 'episode_return', 'generator')")
        td = tensordict_from_plain(state["battle_state"], device=self.device)
        if td.batch_size != self.battle_state.batch_size:
            raise ValueError(f"set_state: the snapshot holds {tuple(td.batch_size)} battles, "
                             f"this env has {tuple(self.battle_state.batch_size)}")
        episode_return = torch.as_tensor(state["episode_return"], dtype=torch.float32)
        if episode_return.shape != (self.num_envs,):
            raise ValueError(f"set_state: episode_return has shape {tuple(episode_return.shape)}, "
                             f"expected ({self.num_envs},)")
        for key, value in td.items(True, True):
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                raise ValueError(f"set_state: the snapshot's battle_state[{key!r}] holds NaN or infinite values")
        if not bool(torch.isfinite(episode_return).all()):
            raise ValueError("set_state: the snapshot's episode_return holds NaN or infinite values")
        self.battle_state = type(self.battle_state).from_tensordict(td)
        self._episode_return = episode_return.to(self.device).clone()
        self._generator.set_state(state["generator"])
        false = torch.zeros((self.num_envs,), dtype=torch.bool, device=self.device)
        return self._output(self.battle_state, false, false)

    def _set_scenario(self, cfg: ScenarioConfig) -> None:
        self._cfg = cfg
        self.const = BattleConstants.from_config(cfg, self.device)
        self._n_random = n_random(self.const)
        self._step_fn = functools.partial(fused_step, self.const)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        b = self.batch_size
        dev = self.device

        def bool_spec(*shape):
            return Categorical(n=2, shape=torch.Size([*b, *shape]), dtype=torch.bool, device=dev)

        obs, act, rew, done = {}, {}, {}, {}
        action_dim = {"detect": DETECT_ACTION_DIM, "attack": ATTACK_ACTION_DIM}
        for group, n in GROUPS.items():
            shape = torch.Size([*b, n])
            obs[group] = Composite(
                observation=Unbounded(shape=(*shape, OBS_DIM), dtype=torch.float32, device=dev),
                alive=bool_spec(n, 1), shape=shape, device=dev,
            )
            act[group] = Composite(
                action=Bounded(-1.0, 1.0, shape=(*shape, action_dim[group]), dtype=torch.float32, device=dev),
                shape=shape, device=dev,
            )
            rew[group] = Composite(
                reward=Unbounded(shape=(*shape, 1), dtype=torch.float32, device=dev), shape=shape, device=dev
            )
            done[group] = Composite(done=bool_spec(n, 1), terminated=bool_spec(n, 1), shape=shape, device=dev)
        obs["state"] = Unbounded(shape=(*b, STATE_DIM), dtype=torch.float32, device=dev)
        obs["episode"] = Composite(
            {k: Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev) for k in EPISODE_KEYS},
            shape=b, device=dev,
        )
        if self.record_events:
            n_slots = self._cfg.sam_max_in_flight
            events = {}
            for key, (dtype, _, _) in EVENT_KEYS.items():
                shape = event_shape(key, n_slots)
                events[key] = (bool_spec(*shape) if dtype == torch.bool
                               else Unbounded(shape=(*b, *shape), dtype=dtype, device=dev))
            obs["events"] = Composite(events, shape=b, device=dev)
        done.update(done=bool_spec(1), terminated=bool_spec(1), truncated=bool_spec(1))
        self._action_shapes = {group: tuple(act[group]["action"].shape) for group in GROUPS}
        self.observation_spec = Composite(obs, shape=b, device=dev)
        self.action_spec = Composite(act, shape=b, device=dev)
        self.reward_spec = Composite(rew, shape=b, device=dev)
        self.done_spec = Composite(done, shape=b, device=dev)

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(int(seed))

    # ------------------------------------------------------------------ reset / step
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        kept, self._kept_leaves = self._last_leaves, None
        false = torch.zeros((self.num_envs,), dtype=torch.bool, device=self.device)
        # Never in place: earlier outputs (e.g. ``alive``, ``("episode", "return")``) may be
        # views of the current tensors and must keep their values.
        if mask is None:
            self.battle_state = self._initial_battles()
            self._episode_return = torch.zeros(self.num_envs, device=self.device)
            return self._output(self.battle_state, false, false)
        rows = mask.nonzero().squeeze(1)
        if not rows.numel():
            return self._output(self.battle_state, false, false)
        fresh = initial_state(self.const, rows.numel(), self._generator)
        state = _with_rows(self.battle_state, rows, fresh)
        last = self._last_observed(self.battle_state)
        self.battle_state = state
        self._episode_return = torch.where(mask, 0.0, self._episode_return)
        if last is None:
            return self._output(state, false, false)
        # Only the reset battles changed: observe those alone and copy the others' rows from
        # the last step's observations (a copy: that step's output keeps its values).
        obs, gstate = (t.index_copy(0, rows, new) for t, new in zip(last, observe_and_state(fresh, self.const)))
        events = None
        if self.record_events and self._last_events is not None:  # the others' rows as last output
            nothing = no_events(rows.numel(), self._cfg.sam_max_in_flight, self.device)
            events = {key: value.index_copy(0, rows, nothing[key]) for key, value in self._last_events.items()}
        out = self._output(state, false, false, obs, gstate, events)
        # every row of a battle not reset equals the last output's (episode statistics and
        # return of the unchanged state, observations copied), flags aside: false here, as in
        # the input unless a done battle was left out of the reset (_reset_proc_data checks)
        self._kept_leaves = kept
        return out

    def _reset_proc_data(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        """TorchRL's merge of a partial reset, without its per-key ``where`` where that is a no-op.

        :class:`~torchrl.envs.EnvBase` merges the reset output into the input ``tensordict``
        row by row: ``torch.where`` on the root ``"_reset"`` over every key, a new copy of each
        tensor, and zeros in the reset rows of input keys the reset does not output (the
        actions). When the input holds this env's last output (the same tensors, unmodified: the
        auto-reset of ``step_and_maybe_reset`` and of collectors), the reset output already
        carries the rows of the battles not reset, so those keys are simply replaced; the result
        is the same tensordict.
        """
        kept, self._kept_leaves = self._kept_leaves, None
        extra = None if tensordict is None or kept is None else self._extra_keys(tensordict, kept, tensordict_reset)
        if extra is not None:
            keep = ~tensordict.get("_reset").reshape(self.num_envs)
            if bool((tensordict.get("done").reshape(self.num_envs) & keep).any()):
                extra = None  # a done battle left out of the reset keeps its flags: the general merge
        if extra is None:
            return super()._reset_proc_data(tensordict, tensordict_reset)
        self._complete_done(self.full_done_spec, tensordict_reset)
        self._reset_check_done(tensordict, tensordict_reset)
        for key in self.reset_keys:
            tensordict.pop(key, None)
        for key in extra:  # zero-padded reset rows, as the where merge gives them
            value = tensordict.get(key)
            tensordict.set(key, torch.where(expand_as_right(keep, value), value, torch.zeros((), dtype=value.dtype, device=value.device)))
        return tensordict.update(tensordict_reset, update_batch_size=True)

    def _extra_keys(self, tensordict: TensorDictBase, leaves: dict, reset_out: TensorDictBase) -> list | None:
        """The input keys the reset does not output, if every other leaf of ``tensordict`` (the
        reset flags aside) is a leaf of the last output, the same tensor not written since, and
        the reset outputs no other key; else ``None`` (the general merge is needed)."""
        if "_reset" not in tensordict.keys():
            return None
        reset_keys = set(self.reset_keys)
        out_keys = set(reset_out.keys(True, True))
        shared, extra = 0, []
        for key, value in tensordict.items(True, True):
            if key in reset_keys:
                continue
            if key not in out_keys:
                extra.append(key)
                continue
            ref = leaves.get(key)
            if ref is None or value is not ref[0] or value._version != ref[1]:
                return None
            shared += 1
        return extra if shared == len(out_keys) else None

    def _last_observed(self, state: BattleState) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The observations and global state last output for ``state``, if still unmodified.

        ``None`` when the last output was of another state or its tensors were changed in place
        since (their version counters moved), so a stale copy can never be returned.
        """
        memo = self._observed_memo
        if memo is None or memo[0] is not state or not _unchanged(memo[3], state, memo[1], memo[2]):
            return None
        return memo[1], memo[2]

    def _reset_mask(self, tensordict: TensorDictBase | None) -> torch.Tensor | None:
        """Battles to reset (``None``: all), from the root ``_reset`` or the groups' ones."""
        if tensordict is None:
            return None
        reset = tensordict.get("_reset", None)
        if reset is None:
            group_resets = [tensordict.get((g, "_reset"), None) for g in GROUPS]
            group_resets = [r.reshape(self.num_envs, -1).any(-1) for r in group_resets if r is not None]
            if not group_resets:
                return None
            reset = torch.stack(group_resets, -1).any(-1)
        reset = reset.reshape(self.num_envs)
        return None if bool(reset.all()) else reset

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        # The battle is not differentiable by contract: detached actions keep a policy's autograd
        # graph (e.g. ``env.rollout`` outside ``no_grad``) out of the battle state, where it would
        # otherwise grow with every step.
        detect_action, attack_action = self.check_actions(tensordict)
        if self._random_rows is None:
            uniforms = torch.rand((self.num_envs, self._n_random), generator=self._generator, device=self.device)
        else:
            uniforms = torch.rand((self.num_envs // self._random_blocks, self._n_random), generator=self._generator,
                                  device=self.device).index_select(0, self._random_rows)
        state, obs, gstate, reward, terminated, truncated, return_step, stats, events = self._step_fn(
            self.battle_state, detect_action, attack_action, uniforms, self.record_events
        )
        self.battle_state = state
        self._remember_observed(state, obs, gstate)
        self._episode_return = self._episode_return + return_step
        return self._output_td(obs, gstate, state.uav_alive, terminated, truncated, stats, reward, events)

    def check_actions(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Both groups' actions of ``tensordict``, checked as every step checks them first.

        Each must be there, have its action spec's shape, be float32 on the env's device, and
        hold no NaN or infinity (finite values outside ``[-1, 1]`` are fine: the battle clips
        them). Found by one sum per group; only a non-finite sum (a NaN, an inf, or finite
        values so large that their sum overflows) takes the exact elementwise look.

        Args:
            tensordict: holds ``("detect", "action")`` and ``("attack", "action")``.

        Returns:
            the detect and attack actions, detached (the battle is not differentiable).

        Raises:
            KeyError: an action is missing (one line naming the group and what was expected).
            ValueError: another shape, dtype or device, or a NaN or infinite value (one line
                naming the group, the expected and received shape or the battle, UAV and column).

        Examples:
            >>> env = SwarmEnv("train-1", num_envs=2, seed=0)
            >>> td = env.rand_action(env.reset())
            >>> td["detect", "action"][1, 3, 0] = float("nan")
            >>> env.check_actions(td)
            Traceback (most recent call last):
            ...
            ValueError: SwarmEnv.step: ('detect', 'action') holds 1 NaN or infinite value(s), the first nan at battle 1, detect_3, column 0; actions must be finite (values outside [-1, 1] are clipped)
        """
        detect_action = self._action(tensordict, "detect")
        attack_action = self._action(tensordict, "attack")
        # a NaN or an inf makes the sum non-finite (one sync on a GPU for both groups)
        if not math.isfinite((detect_action.sum() + attack_action.sum()).item()):
            self._check_finite(detect_action, attack_action)
        return detect_action, attack_action

    def _action(self, tensordict: TensorDictBase, group: str) -> torch.Tensor:
        """The ``(group, "action")`` entry, if it has the action spec's shape, dtype and device."""
        key = (group, "action")
        expected = self._action_shapes[group]
        action = tensordict.get(key, None)
        if action is None:
            raise KeyError(f"SwarmEnv.step: the input has no {key!r} for group {group!r} "
                           f"(expected float32 {expected} on {self.device})")
        if action.shape != expected or action.dtype != torch.float32 or action.device != self.device:
            got = f"shape {tuple(action.shape)}" if action.shape != expected else f"{action.dtype} on {action.device}"
            raise ValueError(f"SwarmEnv.step: {key!r} has {got}, expected {expected} (float32 on {self.device})")
        return action.detach() if action.requires_grad else action

    @staticmethod
    def _check_finite(detect_action: torch.Tensor, attack_action: torch.Tensor) -> None:
        """Raise ``ValueError`` naming the first NaN or infinite action value, if there is one."""
        for group, action in (("detect", detect_action), ("attack", attack_action)):
            bad = ~torch.isfinite(action)
            if bool(bad.any()):
                battle, uav, column = bad.nonzero()[0].tolist()
                raise ValueError(
                    f"SwarmEnv.step: {(group, 'action')!r} holds {int(bad.sum())} NaN or infinite value(s), "
                    f"the first {action[battle, uav, column].item()} at battle {battle}, {group}_{uav}, column {column}; "
                    "actions must be finite (values outside [-1, 1] are clipped)")

    def _output(
        self,
        state: BattleState,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        obs: torch.Tensor | None = None,
        gstate: torch.Tensor | None = None,
        events: dict | None = None,
    ) -> TensorDictBase:
        """The reset output: observations of ``state`` (unless given) with the given flags, no
        reward, and (when recorded) the given events, by default a record of nothing."""
        if obs is None:
            obs, gstate = observe_and_state(state, self.const)
        if self.record_events and events is None:
            events = no_events(self.num_envs, self._cfg.sam_max_in_flight, self.device)
        self._remember_observed(state, obs, gstate)
        return self._output_td(obs, gstate, state.uav_alive, terminated, truncated,
                               _episode_stats(state), None, events)

    def _remember_observed(self, state: BattleState, obs: torch.Tensor, gstate: torch.Tensor) -> None:
        self._observed_memo = (state, obs, gstate, _snapshot(state, obs, gstate))

    def _output_td(
        self,
        obs: torch.Tensor,
        gstate: torch.Tensor,
        alive: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        stats: torch.Tensor,
        reward: torch.Tensor | None,
        events: dict | None = None,
    ) -> TensorDictBase:
        # The step's hot path: every entry already has its final shape, dtype and device, so the
        # tensordicts are assembled without per-entry validation (TensorDict._new_unsafe, the
        # constructor TorchRL's own envs use); check_env_specs and the tests verify the result.
        b, dev = self.num_envs, self.device
        new = TensorDict._new_unsafe
        done = (terminated | truncated).unsqueeze(-1)  # (B, 1)
        terminated = terminated.unsqueeze(-1)
        alive = alive.unsqueeze(-1)  # (B, U, 1)
        if reward is not None:
            reward = reward.unsqueeze(-1)
        out = {}
        start = 0
        for group, n in GROUPS.items():  # two groups: assembling keys, not simulating UAVs
            sl = slice(start, start + n)
            start += n
            shape = torch.Size([b, n, 1])
            entries = {
                "observation": obs[:, sl],
                "alive": alive[:, sl],
                # materialized, not expanded views: TorchRL copies outputs in place into its
                # buffers (e.g. Collector.reset()), which a stride-0 destination refuses
                "done": done.unsqueeze(1).expand(shape).clone(),
                "terminated": terminated.unsqueeze(1).expand(shape).clone(),
            }
            if reward is not None:
                entries["reward"] = reward[:, sl]
            out[group] = new(entries, batch_size=torch.Size([b, n]), device=dev)
        episode = {key: stats[:, i : i + 1] for i, key in enumerate(EPISODE_KEYS[:-1])}
        episode["return"] = self._episode_return.unsqueeze(-1)
        out["episode"] = new(episode, batch_size=self.batch_size, device=dev)
        if events is not None:
            out["events"] = new(dict(events), batch_size=self.batch_size, device=dev)
            self._last_events = events
        out.update(state=gstate, done=done, terminated=terminated, truncated=truncated.unsqueeze(-1))
        td = new(out, batch_size=self.batch_size, device=dev)
        self._last_leaves = {key: (t, t._version) for key, t in td.items(True, True)}
        return td

    # ------------------------------------------------------------------ actions
    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """Uniform random actions in ``[-1, 1)`` for every UAV (the random-policy baseline).

        The same distribution as TorchRL's :meth:`EnvBase.rand_action` (uniform over the
        action spec's box, from torch's global generator, so ``torch.manual_seed`` makes it
        reproducible), drawn directly: the generic spec sampler also compares every sample
        against batch-sized bound tensors (at 4096 battles 1.15 ms against 0.44 ms, of a
        ≈ 17 ms collector step).

        Args:
            tensordict: where to write ``("detect", "action")`` and ``("attack", "action")``
                (default: a new tensordict of batch ``[num_envs]``).

        Returns:
            the tensordict with both groups' actions.

        Examples:
            >>> env = SwarmEnv(num_envs=4, seed=0)
            >>> td = env.rand_action()
            >>> td["attack", "action"].shape, bool(td["detect", "action"].abs().max() <= 1)
            (torch.Size([4, 3, 8]), True)
        """
        b, dev = self.batch_size, self.device
        new = TensorDict._new_unsafe
        dims = {"detect": DETECT_ACTION_DIM, "attack": ATTACK_ACTION_DIM}
        actions = new(
            {
                group: new(
                    {"action": torch.rand((*b, n, dims[group]), device=dev).mul_(2.0).sub_(1.0)},
                    batch_size=torch.Size([*b, n]), device=dev,
                )
                for group, n in GROUPS.items()
            },
            batch_size=b, device=dev,
        )
        if tensordict is None:
            return actions
        return tensordict.update(actions)

    def encode_actions(
        self,
        turn: torch.Tensor,
        accel: torch.Tensor,
        target_choice: torch.Tensor,
        tensordict: TensorDictBase | None = None,
    ) -> TensorDictBase:
        """Write physical-level actions as this env's action entries.

        Target numbers become one-hot logits (``+1`` on the chosen column, ``-1`` elsewhere),
        which the env decodes back with ``argmax``.

        Args:
            turn: ``(B, 7)`` normalized angular velocity in ``[-1, 1]`` (detect UAVs first).
            accel: ``(B, 7)`` normalized acceleration in ``[-1, 1]``.
            target_choice: ``(B, 3)`` int64 target numbers (``TARGET_NAMES`` index, 0 = hold fire).
            tensordict: where to write (default: a new one of batch ``[num_envs]``).

        Returns:
            the tensordict with ``("detect", "action")`` and ``("attack", "action")``.

        Examples:
            >>> env = SwarmEnv(num_envs=2, seed=0)
            >>> td = env.encode_actions(torch.zeros(2, 7), torch.ones(2, 7), torch.tensor([[4, 0, 0]] * 2))
            >>> td["attack", "action"][0, 0].tolist()
            [0.0, 1.0, -1.0, -1.0, -1.0, -1.0, 1.0, -1.0]
        """
        if tensordict is None:
            tensordict = TensorDict(batch_size=self.batch_size, device=self.device)
        logits = torch.full((*target_choice.shape, N_TARGETS), -1.0, device=self.device)
        logits.scatter_(-1, target_choice.unsqueeze(-1), 1.0)
        motion = torch.stack((turn, accel), -1).to(self.device, torch.float32)  # (B, 7, 2)
        tensordict.set(("detect", "action"), motion[:, :N_DETECT].contiguous())
        tensordict.set(("attack", "action"), torch.cat((motion[:, N_DETECT:], logits), -1))
        return tensordict

    def scripted_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """The scripted red doctrine's actions for the current battles (a baseline policy).

        Reads ``env.battle_state`` (only what red may know, see
        :func:`uavswarm.scenario.scripted_policy`), so it is a policy for this env only:
        ``env.rollout(n, policy=env.scripted_action)``.

        Args:
            tensordict: where to write the actions (default: a new one).

        Examples:
            >>> env = SwarmEnv("train-1", num_envs=4, seed=0)
            >>> td = env.rollout(200, policy=env.scripted_action)
            >>> td["next", "done"].any().item()
            True
        """
        turn, accel, choice = scripted_policy(self.battle_state, self.const)
        return self.encode_actions(turn, accel, choice, tensordict)

    # ------------------------------------------------------------------ rendering
    def render(self, index: int = 0):
        """An RGB frame ``(H, W, 3)`` uint8 of battle ``index`` (see :mod:`uavswarm.envs.render`).

        Args:
            index: which of the ``num_envs`` battles to draw.

        Examples:
            >>> env = SwarmEnv("train-1", seed=0); _ = env.reset()
            >>> frame = env.render()  # doctest: +SKIP
        """
        if not 0 <= index < self.num_envs:
            raise IndexError(f"index={index} is out of range for {self.num_envs} battles")
        try:
            from uavswarm.envs.render import render_battle
        except ImportError as err:
            raise ImportError(f"rendering needs uavswarm.envs.render.render_battle, which is unavailable: {err}") from err
        return render_battle(self.battle_state, self.const, index=index)
