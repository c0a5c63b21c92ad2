"""Force, weapon, blue-doctrine and layout settings of the battle, and the named scenarios.

This is the single place where every number of the battle lives (paper §3.1, Tables 1–2, and
the documented defaults for what the paper leaves open). The pure tensor functions of
:mod:`uavswarm.scenario` read a :class:`ScenarioConfig` (through :class:`BattleConstants`,
its tensor form) and :class:`uavswarm.envs.SwarmEnv` builds one from a scenario name plus
keyword overrides. Units: kilometres, seconds, radians; km/s for speeds.

Scenario names: ``train-1``, ``train-2`` (training, §5.1), ``test-1``, ``test-2`` (test) and
``random`` (the meta-training task distribution: command post, airport and fire units re-drawn
per battle at every reset within the bounds ``random_*``). :func:`layout_set` makes one
scenario of several fixed layouts (e.g. the two training scenarios), one drawn per battle at
every reset.
"""

from __future__ import annotations

import dataclasses
import math

from uavswarm.config import Config, ConfigError, check_choice, check_range

__all__ = [
    "ScenarioConfig",
    "SCENARIO_NAMES",
    "scenario_config",
    "layout_set",
    "N_DETECT",
    "N_ATTACK",
    "N_UAV",
    "N_FIRE_UNITS",
    "N_TARGETS",
    "TARGET_NAMES",
]

#: Force setting of §3.1.1 (fixed: the agent groups and their specs depend on them).
N_DETECT = 4
N_ATTACK = 3
N_UAV = N_DETECT + N_ATTACK
N_FIRE_UNITS = 3
#: Target-selection choices of an attack UAV (Table 1, ``M_i``), in logit-column order.
TARGET_NAMES = ("hold", "fire_unit_0", "fire_unit_1", "fire_unit_2", "command_post", "airport")
N_TARGETS = len(TARGET_NAMES)

Point = tuple[float, float]
#: One fixed blue layout: ``(command_post, airport, fire_units)``.
Layout = tuple[Point, Point, tuple[Point, ...]]

# Red starts in the west, in two echelons: detect UAVs ahead, attack UAVs behind (§5.1: the red
# start positions are fixed for every scenario).
_RED_DETECT_START: tuple[Point, ...] = ((25.0, 105.0), (25.0, 115.0), (25.0, 125.0), (25.0, 135.0))
_RED_ATTACK_START: tuple[Point, ...] = ((10.0, 110.0), (10.0, 120.0), (10.0, 130.0))


@dataclasses.dataclass
class ScenarioConfig(Config):
    """All settings of one battle (paper §3; Tables 1–2). Units: km, s, rad.

    Args:
        name: scenario label, only for display.
        map_size: side of the square map ``x_max = y_max`` (§5.1: 240 km).
        dt: simulation time step in seconds.
        max_steps: episode length (truncation) in steps.
        v_min, v_max: speed limits of eq. 9 (km/s).
        max_turn_rate: ``|ϖ|`` limit (rad/s); action column 0 is scaled by it.
        max_accel: ``|u|`` limit (km/s²); action column 1 is scaled by it.
        start_speed: initial speed of every red UAV (km/s).
        start_heading: initial heading of every red UAV (rad, 0 = east).
        detect_uav_range: detection range of a detect UAV (§3.1.1: 10 km).
        attack_uav_range: detection range of an attack UAV (§3.1.1: 35 km).
        shoot_range: ARM/ATG shooting range (§3.1.3: 30 km).
        high_kill_range: launches at or inside this distance use ``kill_prob_high``; beyond it,
            up to ``shoot_range``, ``kill_prob_low`` (the paper names the zones, not the bound).
        arm_per_uav, atg_per_uav: missiles per attack UAV (§3.1.1: 4 + 4).
        red_reload_steps: steps an attack UAV waits after a launch before the next one.
        hit_prob: ARM/ATG hit rate (§3.1.3: 0.8).
        kill_prob_high, kill_prob_low: kill probability given a hit (§3.1.3: 0.75 / 0.55).
        sam_range: fire-unit attack range (§3.1.1: 35 km).
        radar_range: guidance-radar detection range (§3.1.1: 40 km); a SAM in flight needs its
            target inside it.
        alert_range: blue's early warning cues a fire unit when a live red UAV is this close.
        radar_on_prob: per-step probability that a cued fire unit switches its radar on
            (random radar-on timing: geometric delay, mean ``1/p`` steps).
        reaction_delay: steps between radar-on and the first possible launch.
        fire_prob: per-step probability that a ready fire unit with a target in range fires
            (random firing timing).
        salvo_max: a salvo is 1..salvo_max missiles, uniform (random number of missiles).
        sam_missiles: missiles stocked per fire unit.
        sam_max_in_flight: missiles one fire unit can guide at once.
        sam_speed: SAM missile speed (km/s).
        sam_kill_prob: kill probability of a SAM reaching its target.
        sam_max_flight: SAM self-destruct time (s).
        reward_win, reward_loss, reward_command_post, reward_airport, reward_radar,
        reward_detect_lost, reward_attack_lost: Table 2 weights.
        shaping_lambda: ``λ`` of Table 2's distance reward, per km of closing on the nearest
            fire unit (potential-difference form, see ``docs/environment.md``).
        command_post, airport: strategic target positions.
        fire_units: the three fire-unit positions.
        red_detect_start, red_attack_start: red start positions (fixed per scenario).
        randomize_layout: re-draw command post, airport and fire units at every reset.
        random_command_post_x, random_command_post_y: box for the random command post.
        random_airport_dist: distance range of the airport from the command post.
        random_fire_unit_dist: distance range of each fire unit from the command post.
        layouts: a set of fixed layouts ``(command_post, airport, fire_units)``; when not empty,
            every battle draws one of them, uniformly, at each reset of that battle, and keeps
            it to its end (``command_post``, ``airport`` and ``fire_units`` are then unused).
            Build it with :func:`layout_set`.

    Examples:
        >>> cfg = scenario_config("train-1", max_steps=120)
        >>> cfg.max_steps, cfg.shoot_range
        (120, 30.0)
        >>> scenario_config("train-1", hit_prob=1.5)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: hit_prob=1.5 is out of range: must be <= 1.0
    """

    name: str = "custom"
    map_size: float = 240.0
    dt: float = 10.0
    max_steps: int = 150
    v_min: float = 0.1
    v_max: float = 0.25
    max_turn_rate: float = 0.04
    max_accel: float = 0.005
    start_speed: float = 0.2
    start_heading: float = 0.0
    detect_uav_range: float = 10.0
    attack_uav_range: float = 35.0
    shoot_range: float = 30.0
    high_kill_range: float = 15.0
    arm_per_uav: int = 4
    atg_per_uav: int = 4
    red_reload_steps: int = 2
    hit_prob: float = 0.8
    kill_prob_high: float = 0.75
    kill_prob_low: float = 0.55
    sam_range: float = 35.0
    radar_range: float = 40.0
    alert_range: float = 60.0
    radar_on_prob: float = 0.5
    reaction_delay: int = 1
    fire_prob: float = 0.6
    salvo_max: int = 2
    sam_missiles: int = 8
    sam_max_in_flight: int = 4
    sam_speed: float = 1.0
    sam_kill_prob: float = 0.6
    sam_max_flight: float = 60.0
    reward_win: float = 10.0
    reward_loss: float = 0.0
    reward_command_post: float = 5.0
    reward_airport: float = 3.0
    reward_radar: float = 2.0
    reward_detect_lost: float = -0.5
    reward_attack_lost: float = -1.0
    shaping_lambda: float = 0.01
    command_post: Point = (200.0, 130.0)
    airport: Point = (215.0, 100.0)
    fire_units: tuple[Point, ...] = ((176.0, 142.0), (177.0, 118.0), (188.0, 152.0))
    red_detect_start: tuple[Point, ...] = _RED_DETECT_START
    red_attack_start: tuple[Point, ...] = _RED_ATTACK_START
    randomize_layout: bool = False
    random_command_post_x: Point = (150.0, 215.0)
    random_command_post_y: Point = (40.0, 200.0)
    random_airport_dist: Point = (20.0, 40.0)
    random_fire_unit_dist: Point = (18.0, 28.0)
    layouts: tuple[Layout, ...] = ()

    def check(self) -> None:
        check_range("map_size", self.map_size, 0.0, low_open=True)
        check_range("dt", self.dt, 0.0, low_open=True)
        check_range("max_steps", self.max_steps, 1)
        check_range("v_min", self.v_min, 0.0, low_open=True)
        check_range("v_max", self.v_max, self.v_min)
        check_range("start_speed", self.start_speed, self.v_min, self.v_max)
        check_range("max_turn_rate", self.max_turn_rate, 0.0)
        check_range("max_accel", self.max_accel, 0.0)
        for key in ("detect_uav_range", "attack_uav_range", "shoot_range", "sam_range",
                    "radar_range", "alert_range", "sam_speed", "sam_max_flight"):
            check_range(key, getattr(self, key), 0.0, low_open=True)
        check_range("high_kill_range", self.high_kill_range, 0.0, self.shoot_range)
        for key in ("hit_prob", "kill_prob_high", "kill_prob_low", "radar_on_prob", "fire_prob",
                    "sam_kill_prob"):
            check_range(key, getattr(self, key), 0.0, 1.0)
        for key in ("arm_per_uav", "atg_per_uav", "red_reload_steps", "reaction_delay", "sam_missiles"):
            check_range(key, getattr(self, key), 0)
        check_range("salvo_max", self.salvo_max, 1)
        check_range("sam_max_in_flight", self.sam_max_in_flight, 1)
        check_range("shaping_lambda", self.shaping_lambda, 0.0)
        if len(self.fire_units) != N_FIRE_UNITS:
            raise ConfigError(f"fire_units must hold {N_FIRE_UNITS} points, got {len(self.fire_units)}")
        if len(self.red_detect_start) != N_DETECT:
            raise ConfigError(f"red_detect_start must hold {N_DETECT} points, got {len(self.red_detect_start)}")
        if len(self.red_attack_start) != N_ATTACK:
            raise ConfigError(f"red_attack_start must hold {N_ATTACK} points, got {len(self.red_attack_start)}")
        points = {"command_post": [self.command_post], "airport": [self.airport],
                  "fire_units": self.fire_units, "red_detect_start": self.red_detect_start,
                  "red_attack_start": self.red_attack_start}
        for key, pts in points.items():
            for p in pts:
                if not (0.0 <= p[0] <= self.map_size and 0.0 <= p[1] <= self.map_size):
                    raise ConfigError(f"{key}={p!r} lies outside the {self.map_size} km map")
        for key in ("random_command_post_x", "random_command_post_y"):
            lo, hi = getattr(self, key)
            if not 0.0 <= lo <= hi <= self.map_size:
                raise ConfigError(f"{key}={(lo, hi)!r} must satisfy 0 <= low <= high <= map_size")
        for key in ("random_airport_dist", "random_fire_unit_dist"):
            lo, hi = getattr(self, key)
            if not 0.0 <= lo <= hi:
                raise ConfigError(f"{key}={(lo, hi)!r} must satisfy 0 <= low <= high")
        check_range("start_heading", self.start_heading, -math.pi, math.pi)
        if self.layouts and self.randomize_layout:
            raise ConfigError("layouts and randomize_layout=True exclude each other: a battle's layout "
                              "comes either from the set or from the task distribution")
        for i, (cp, ap, fu) in enumerate(self.layouts):
            if len(fu) != N_FIRE_UNITS:
                raise ConfigError(f"layouts[{i}] must hold {N_FIRE_UNITS} fire units, got {len(fu)}")
            for p in (cp, ap, *fu):
                if not (0.0 <= p[0] <= self.map_size and 0.0 <= p[1] <= self.map_size):
                    raise ConfigError(f"layouts[{i}] point {p!r} lies outside the {self.map_size} km map")

    def sample_task(self, generator=None, name: str | None = None) -> "ScenarioConfig":
        """One task of the task distribution: a copy with a freshly drawn, *fixed* blue layout.

        Meta-training samples tasks with this: every battle of an environment built from the
        returned config uses the same command post, airport and fire units (``randomize_layout``
        is off), while ``scenario_config("random")`` itself re-draws the layout per battle at
        every reset. The draw uses the ``random_*`` bounds (see
        :func:`uavswarm.scenario.sample_layout`).

        Args:
            generator: a CPU ``torch.Generator`` for reproducible tasks (``None``: torch's global RNG).
            name: label of the task (default ``"<name>-task"``).

        Returns:
            a validated :class:`ScenarioConfig`.

        Examples:
            >>> import torch
            >>> task = scenario_config("random").sample_task(torch.Generator().manual_seed(3))
            >>> task.randomize_layout, len(task.fire_units)
            (False, 3)
            >>> task == scenario_config("random").sample_task(torch.Generator().manual_seed(3))
            True
        """
        from uavswarm.scenario.state import sample_layout  # torch-side; avoids an import cycle

        cp, ap, fu = sample_layout(self, 1, generator)
        as_point = lambda t: (float(t[0]), float(t[1]))  # noqa: E731
        return self.replace(
            name=name or f"{self.name}-task",
            randomize_layout=False,
            command_post=as_point(cp[0].tolist()),
            airport=as_point(ap[0].tolist()),
            fire_units=tuple(as_point(p) for p in fu[0].tolist()),
        )


# Named layouts (§5.1): they differ in command post, airport and SAM positions; the red start
# is shared. Each screens the command post with the fire units 22-26 km in front of it (towards
# red), so their 35 km envelopes must be crossed before the command post is in ATG range.
_LAYOUTS: dict[str, dict] = {
    "train-1": dict(command_post=(200.0, 130.0), airport=(215.0, 100.0),
                    fire_units=((176.0, 142.0), (177.0, 118.0), (188.0, 152.0))),
    "train-2": dict(command_post=(195.0, 85.0), airport=(210.0, 120.0),
                    fire_units=((172.0, 95.0), (175.0, 70.0), (186.0, 108.0))),
    "test-1": dict(command_post=(205.0, 175.0), airport=(225.0, 200.0),
                   fire_units=((182.0, 168.0), (190.0, 155.0), (195.0, 197.0))),
    "test-2": dict(command_post=(185.0, 50.0), airport=(210.0, 40.0),
                   fire_units=((162.0, 58.0), (170.0, 70.0), (165.0, 35.0))),
    "random": dict(randomize_layout=True),
}
SCENARIO_NAMES = tuple(_LAYOUTS)


def scenario_config(name: str | ScenarioConfig = "train-1", **overrides) -> ScenarioConfig:
    """The :class:`ScenarioConfig` of a named scenario (or a given config) with overrides.

    Args:
        name: one of :data:`SCENARIO_NAMES` or a :class:`ScenarioConfig`.
        **overrides: field values replacing the scenario's; unknown keys, wrong types and
            out-of-range values raise :class:`~uavswarm.config.ConfigError`.

    Examples:
        >>> scenario_config("test-2").command_post
        (185.0, 50.0)
        >>> scenario_config("train-3")
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: scenario='train-3' is not one of 'train-1', 'train-2', 'test-1', 'test-2', 'random'
    """
    if isinstance(name, ScenarioConfig):
        base = name
    else:
        check_choice("scenario", name, SCENARIO_NAMES)
        base = ScenarioConfig(name=name, **_LAYOUTS[name])
    return base.replace(**overrides) if overrides else base


#: Fields of a scenario that :func:`layout_set` takes from the set instead of requiring equal.
_LAYOUT_FIELDS = ("name", "command_post", "airport", "fire_units")


def layout_set(scenarios, *, name: str | None = None, **overrides) -> ScenarioConfig:
    """One scenario whose battles each draw one of ``scenarios``' layouts at every reset.

    The scenarios must agree on everything but their blue layout (command post, airport, fire
    units) and name; the result is the first one with ``layouts`` holding every layout in
    order. An env built on it runs each battle to its own end on the layout drawn at that
    battle's (partial) reset, uniformly from the set with the env's seeded generator, so
    training on several scenarios never restarts battles in flight and no transition joins
    two layouts (``docs/environment.md``, "Several layouts in one env").

    Args:
        scenarios: names or :class:`ScenarioConfig` objects (at least one; a repeated entry
            is drawn that much more often). None may itself be random or a layout set.
        name: label of the result (default: the names joined by ``+``).
        **overrides: fields to change in every scenario first (e.g. ``max_steps``).

    Returns:
        a validated :class:`ScenarioConfig` with ``layouts`` set.

    Examples:
        >>> both = layout_set(["train-1", "train-2"], max_steps=120)
        >>> both.name, len(both.layouts), both.max_steps
        ('train-1+train-2', 2, 120)
        >>> both.layouts[1][0] == scenario_config("train-2").command_post
        True
        >>> layout_set(["train-1", scenario_config("train-2", sam_speed=2.0)])
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: layout_set: scenario 'train-2' differs from 'train-1' in sam_speed (2.0 != 1.0); only the layouts may differ
    """
    if isinstance(scenarios, (str, ScenarioConfig)):
        scenarios = [scenarios]
    configs = [scenario_config(s, **overrides) for s in scenarios]
    if not configs:
        raise ConfigError("layout_set needs at least one scenario")
    first = configs[0]
    for cfg in configs:
        if cfg.randomize_layout or cfg.layouts:
            raise ConfigError(f"layout_set: scenario {cfg.name!r} has no fixed layout (it is random or a layout set)")
        for f in dataclasses.fields(cfg):
            a, b = getattr(cfg, f.name), getattr(first, f.name)
            if f.name not in _LAYOUT_FIELDS and a != b:
                raise ConfigError(f"layout_set: scenario {cfg.name!r} differs from {first.name!r} in "
                                  f"{f.name} ({a!r} != {b!r}); only the layouts may differ")
    layouts = tuple((cfg.command_post, cfg.airport, tuple(cfg.fire_units)) for cfg in configs)
    return first.replace(name=name or "+".join(cfg.name for cfg in configs), layouts=layouts)
