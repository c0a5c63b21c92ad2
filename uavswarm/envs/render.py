"""Pictures of the battle: one RGB frame per state, and animated GIFs of whole episodes.

This is the eye on :mod:`uavswarm.scenario`: :func:`render_battle` draws one battle of a batched
:class:`~uavswarm.scenario.BattleState` (the god's view: blue's silent fire units are drawn
too) with matplotlib's Agg canvas, no screen needed. :class:`uavswarm.envs.SwarmEnv.render`
and :class:`uavswarm.envs.SwarmParallelEnv.render` call it; :class:`EpisodeRecorder` keeps the
states of one battle so frames show the UAV tracks and the shots of the last steps;
:func:`record_episode` plays one episode of a :class:`~uavswarm.envs.SwarmEnv` under a policy
and writes it as a GIF (:func:`save_gif`) and, when the env records events, the battle's
after-action log beside it (:func:`write_event_log`, JSON lines). What each mark means is in
``docs/rendering.md``.

A :class:`BattleRenderer` builds its figure and artists once and only moves them from frame to
frame, so a frame costs a few tens of milliseconds. matplotlib is imported on first use, so
importing :mod:`uavswarm.envs` stays cheap for training processes that never draw.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import torch

from uavswarm.scenario.config import N_ATTACK, N_DETECT, N_FIRE_UNITS, N_UAV
from uavswarm.scenario.state import BattleConstants, BattleState

__all__ = [
    "BattleRenderer",
    "render_battle",
    "EpisodeRecorder",
    "save_gif",
    "record_episode",
    "write_event_log",
    "event_log_path",
    "battle_outcome",
    "COLORS",
]

#: Colours of the marks (matplotlib colour strings); tests and docs refer to them by name.
COLORS = {
    "background": "#f3f0e6",
    "grid": "#d8d3c4",
    "blue": "#1f4e9c",
    "radar_emitting": "#2b7bff",
    "radar_silent": "#7d93b8",
    "destroyed": "#6e6e6e",
    "wreck": "#111111",
    "detect": "#f07a3a",
    "attack": "#b00020",
    "sam": "#0020c0",
    "arm": "#c020c0",
    "atg": "#ff9800",
    "kill": "#ffe000",
}

_SHOT_TRAIL = 3  # steps a red shot stays drawn (current step and the two before, fading)
_UAV_LENGTH = {"detect": 5.5, "attack": 7.5}  # km, length of the heading triangle


def battle_outcome(state: BattleState, const: BattleConstants, index: int | None = None) -> str:
    """``"red wins"``, ``"blue wins"`` or ``"in progress"`` for one battle.

    Red wins iff the command post is destroyed; blue has won once red cannot win any more (no
    live attack UAV with an ATG missile left) or the episode length is reached, as in
    :func:`uavswarm.scenario.battle_step`.

    Args:
        state: a batched state (then ``index`` picks the battle) or one battle (``batch_size=[]``).
        const: the battle constants.
        index: which battle of a batched state.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> battle_outcome(initial_state(const, 2), const, index=1)
        'in progress'
    """
    s = _one_battle(state, index or 0)
    if bool(s.command_post_destroyed):
        return "red wins"
    can_win = bool((s.uav_alive[N_DETECT:] & (s.atg_left > 0)).any())
    if not can_win or int(s.step) >= const.cfg.max_steps:
        return "blue wins"
    return "in progress"


def _one_battle(state: BattleState, index: int) -> BattleState:
    """The battle ``index`` of ``state`` on the CPU, unbatched."""
    if len(state.batch_size) == 0:
        return state.to("cpu") if state.device not in (None, torch.device("cpu")) else state
    n = state.batch_size[0]
    if not -n <= index < n:
        raise IndexError(f"index={index} is out of range for a state of {n} battles")
    s = state[index]
    return s.to("cpu") if s.device not in (None, torch.device("cpu")) else s


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


class BattleRenderer:
    """Draws one battle per call on a figure it builds once (matplotlib Agg, no screen).

    Marks: the 240 × 240 km map; the command post (star) and airport (square), greyed and
    crossed out once destroyed; each fire unit (triangle) with its guidance-radar range (40 km,
    thin) and SAM range (35 km, thick) — dashed grey-blue while the radar is silent, solid and
    shaded while it emits, dotted grey and crossed out once destroyed — and a red ring once red
    has located it; red detect (orange) and attack (dark red) UAVs as heading triangles with
    their detection ranges (10 / 35 km, dotted) and the attack UAVs' 30 km shooting range
    (dashed), wrecks as crosses; UAV tracks; SAM missiles in flight (blue dots, dotted line to
    their target); red ARM (magenta) and ATG (orange) shots of the last steps, a yellow burst
    where a shot killed; a title with the scenario, the step, both sides' scores and the
    outcome.

    Args:
        size: ``(width, height)`` of the frame in pixels.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> frame = BattleRenderer((320, 320)).render(initial_state(const, 1), const)
        >>> frame.shape, frame.dtype
        ((320, 320, 3), dtype('uint8'))
    """

    def __init__(self, size: tuple[int, int] = (640, 640)):
        if len(size) != 2 or min(size) < 64 or max(size) > 4096 or any(int(v) != v for v in size):
            raise ValueError(f"size={size!r} must be (width, height) in whole pixels between 64 and 4096")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.size = (int(size[0]), int(size[1]))
        width, height = self.size
        dpi = 100
        self._scale = min(width, height) / 640.0  # fonts and line widths follow the frame size
        self.fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        top = 1.0 - 0.125 * 640.0 / height
        self.ax = self.fig.add_axes((0.075, 0.045, 0.9, top - 0.055))
        self._map_size: float | None = None
        self._build()
        # Three layers, cheapest first (blitting): the axes decoration and the legend are drawn
        # once into a cached background; blue's side (fire units, envelopes, targets, their
        # labels) changes only on events and is cached per blue situation; red's side (UAVs,
        # tracks, missiles, shots, the clock) is drawn every frame. The header texts are cached
        # per content. Glyph rendering is the dearest part of a frame, hence the caches.
        self._header = [self._title, *self._status, self._badge]
        self._blue = sorted(
            [*self._radar_circles, *self._sam_circles, *self._fire_unit_marks, self._fire_unit_located,
             *self._fire_unit_labels, self._command_post, self._airport, self._wrecks_blue,
             *self._target_labels],
            key=lambda a: a.get_zorder(),
        )
        blue_ids = {id(a) for a in self._blue} | {id(a) for a in self._header}
        self._red = sorted(
            [a for a in (*self.ax.patches, *self.ax.lines, *self.ax.collections, *self.ax.texts, *self.fig.texts)
             if id(a) not in blue_ids],
            key=lambda a: a.get_zorder(),
        )
        for artist in [*self._blue, *self._red, *self._header]:
            artist.set_animated(True)
        self._background = None
        self._legend_region = None
        self._header_bbox = None
        self._header_key: tuple | None = None
        self._header_region = None
        self._blue_key: tuple | None = None
        self._blue_region = None

    # ------------------------------------------------------------------ construction
    def _fs(self, points: float) -> float:
        return points * self._scale

    def _build(self) -> None:
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Circle, Polygon

        ax, fs, c = self.ax, self._fs, COLORS
        ax.set_facecolor(c["background"])
        ax.set_aspect("equal", adjustable="box")
        ax.tick_params(labelsize=fs(7), length=fs(2.5), pad=fs(1.5))
        ax.set_xlabel("x (km)", fontsize=fs(7), labelpad=fs(1))
        ax.set_ylabel("y (km)", fontsize=fs(7), labelpad=fs(1))
        ax.grid(True, color=c["grid"], linewidth=0.6 * self._scale, zorder=0)
        ax.set_axisbelow(True)
        lw = self._scale
        label_box = dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75)

        def circle(z: int) -> Circle:
            return ax.add_patch(Circle((0, 0), 1.0, fill=True, zorder=z, visible=False))

        # Fire units: radar (40 km) and SAM (35 km) envelopes, the unit, wreck cross, located ring.
        self._radar_circles = [circle(2) for _ in range(N_FIRE_UNITS)]
        self._sam_circles = [circle(3) for _ in range(N_FIRE_UNITS)]
        self._fire_unit_marks = [
            ax.plot([], [], "^", ms=9 * lw, mew=1.0 * lw, zorder=8)[0] for _ in range(N_FIRE_UNITS)
        ]
        self._fire_unit_located = ax.plot(
            [], [], "o", ms=15 * lw, mfc="none", mec=c["attack"], mew=1.3 * lw, zorder=7
        )[0]
        self._fire_unit_labels = [
            ax.text(0, 0, "", fontsize=fs(6.5), zorder=12, ha="right", va="center",
                    color=c["blue"], clip_on=True, bbox=label_box)
            for _ in range(N_FIRE_UNITS)
        ]
        # Strategic targets.
        self._command_post = ax.plot([], [], "*", ms=17 * lw, mew=1.0 * lw, mec="white", zorder=9)[0]
        self._airport = ax.plot([], [], "s", ms=10 * lw, mew=1.0 * lw, mec="white", zorder=9)[0]
        self._wrecks_blue = ax.plot([], [], "x", ms=13 * lw, mew=2.6 * lw, color=c["wreck"], zorder=10)[0]
        self._target_labels = [
            ax.text(0, 0, name, fontsize=fs(7), fontweight="bold", zorder=12, ha="center", va="top",
                    color=c["blue"], clip_on=True, bbox=label_box)
            for name in ("command post", "airport")
        ]
        # Red UAVs: sensing / shooting envelopes, tracks, heading triangles, wrecks, labels.
        self._uav_range_circles = [circle(4) for _ in range(N_UAV)]
        self._shoot_circles = [circle(4) for _ in range(N_ATTACK)]
        self._tracks = LineCollection([], linewidths=1.1 * lw, zorder=5)
        ax.add_collection(self._tracks)
        self._uav_shapes = [
            ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, zorder=11, linewidth=0.6 * lw,
                                 edgecolor="black"))
            for _ in range(N_UAV)
        ]
        self._uav_wrecks = ax.plot([], [], "X", ms=8 * lw, mew=0.8 * lw, mec="black", zorder=10)[0]
        # UAV names as text-path markers: drawn as cached paths, far cheaper than glyphs.
        self._uav_labels = [
            ax.plot([], [], ls="none", zorder=12, ms=9 * lw, mew=0.0,
                    marker=rf"$\mathrm{{{'D' if i < N_DETECT else 'A'}{i if i < N_DETECT else i - N_DETECT}}}$",
                    color=c["detect"] if i < N_DETECT else c["attack"])[0]
            for i in range(N_UAV)
        ]
        # Missiles: SAMs in flight with their guidance line; red shots and kills.
        self._sam_guidance = LineCollection([], linewidths=0.8 * lw, linestyles=":", colors=c["sam"], zorder=6)
        ax.add_collection(self._sam_guidance)
        self._sams = ax.plot([], [], "o", ms=5.0 * lw, color=c["sam"], mec="white", mew=0.5 * lw, zorder=13)[0]
        self._shots = LineCollection([], linewidths=2.0 * lw, zorder=12)
        ax.add_collection(self._shots)
        self._kills = ax.plot([], [], "*", ms=22 * lw, color=c["kill"], mec=c["wreck"], mew=0.8 * lw, zorder=14)[0]
        # Text.
        self._title = self.fig.text(0.075, 1.0 - 0.03 * 640 / self.size[1], "", ha="left", va="center",
                                    fontsize=fs(11), fontweight="bold")
        self._status = [
            self.fig.text(0.075, 1.0 - (0.066 + 0.03 * k) * 640 / self.size[1], "", ha="left", va="center",
                          fontsize=fs(7.5), color=col)
            for k, col in enumerate((c["blue"], c["attack"]))
        ]
        self._clock = self.fig.text(0.975, 1.0 - 0.03 * 640 / self.size[1], "", ha="right", va="center",
                                    fontsize=fs(8), color="#333333")
        self._badge = self.fig.text(0.975, 1.0 - 0.081 * 640 / self.size[1], "", ha="right", va="center",
                                    fontsize=fs(10), fontweight="bold",
                                    bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="black", lw=lw))
        self._legend(ax)

    def _legend(self, ax) -> None:
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        c, lw = COLORS, self._scale
        tri = dict(marker=(3, 0, -90), linestyle="none", ms=8 * lw, mec="black", mew=0.5 * lw)
        handles = [
            Line2D([], [], mfc=c["detect"], label="detect UAV (10 km sensor)", **tri),
            Line2D([], [], mfc=c["attack"], label="attack UAV (35 km sensor, 30 km shot)", **tri),
            Line2D([], [], marker="X", ls="none", mfc="#999999", mec="black", ms=7 * lw, label="UAV lost"),
            Line2D([], [], marker="^", ls="none", color=c["blue"], ms=7 * lw, label="fire unit (40 km radar, 35 km SAM)"),
            Patch(fc="none", ec=c["radar_silent"], ls="--", lw=lw, label="radar silent"),
            Patch(fc=(0.17, 0.48, 1.0, 0.12), ec=c["blue"], lw=1.9 * lw, label="radar emitting"),
            Patch(fc="none", ec=c["destroyed"], ls=":", lw=lw, label="radar destroyed"),
            Line2D([], [], marker="o", ls="none", mfc="none", mec=c["attack"], ms=9 * lw, mew=1.2 * lw,
                   label="located by red"),
            Line2D([], [], marker="o", color=c["sam"], ls=":", ms=4 * lw, lw=0.8 * lw, label="SAM in flight"),
            Line2D([], [], color=c["arm"], lw=2 * lw, label="ARM shot"),
            Line2D([], [], color=c["atg"], lw=2 * lw, label="ATG shot"),
            Line2D([], [], marker="*", ls="none", mfc=c["kill"], mec=c["wreck"], ms=10 * lw, label="kill"),
        ]
        leg = ax.legend(handles=handles, loc="lower left", fontsize=self._fs(5.8), framealpha=0.85,
                        borderpad=0.4, labelspacing=0.3, handlelength=1.6, handletextpad=0.5, ncol=1)
        leg.set_zorder(20)
        self._legend_artist = leg

    # ------------------------------------------------------------------ geometry helpers
    def map_to_pixel(self, x: float, y: float) -> tuple[int, int]:
        """Pixel ``(row, col)`` of the map point ``(x, y)`` km in the frames this renderer makes.

        Valid after the first :meth:`render` (which fixes the map size).

        Args:
            x, y: map coordinates in km.

        Examples:
            >>> from uavswarm.scenario import ScenarioConfig, initial_state
            >>> const = BattleConstants.from_config(ScenarioConfig())
            >>> r = BattleRenderer((320, 320)); _ = r.render(initial_state(const, 1), const)
            >>> row, col = r.map_to_pixel(0.0, 0.0); row > r.map_to_pixel(0.0, 240.0)[0]
            True
        """
        if self._map_size is None:
            raise RuntimeError("map_to_pixel needs one render() first (it fixes the map limits)")
        px, py = self.ax.transData.transform((x, y))
        return int(round(self.size[1] - py - 0.5)), int(round(px - 0.5))

    @staticmethod
    def _triangle(pos: np.ndarray, heading: float, length: float) -> np.ndarray:
        fwd = np.array([math.cos(heading), math.sin(heading)])
        side = np.array([-fwd[1], fwd[0]])
        tip = pos + 0.6 * length * fwd
        back = pos - 0.4 * length * fwd
        return np.stack([tip, back + 0.35 * length * side, back - 0.35 * length * side])

    @staticmethod
    def _style_circle(circle, center, radius, *, edge, face="none", ls="-", lw=1.0, alpha=1.0,
                      visible=True) -> None:
        from matplotlib.colors import to_rgba

        circle.set_visible(visible)
        if not visible:
            return
        circle.set_center(center)
        circle.set_radius(radius)
        circle.set_edgecolor(to_rgba(edge, alpha))
        circle.set_facecolor(face)
        circle.set_linestyle(ls)
        circle.set_linewidth(lw)

    # ------------------------------------------------------------------ drawing
    def render(
        self,
        state: BattleState,
        const: BattleConstants,
        index: int = 0,
        *,
        history: Sequence[BattleState] | np.ndarray | torch.Tensor | None = None,
        info: Mapping[str, float] | None = None,
    ) -> np.ndarray:
        """The RGB frame of battle ``index`` of ``state``.

        Args:
            state: a batched :class:`BattleState` (or one battle, ``batch_size=[]``).
            const: the battle constants (map size, ranges, scenario name, episode length).
            index: which battle of the batch.
            history: earlier states of the same battle, oldest first (batched like ``state`` or
                one battle each) — their UAV positions make the tracks and their shots stay
                drawn for a few steps; or an array ``(T, 7, 2)`` of earlier UAV positions (km).
            info: extra numbers for the status line, e.g. ``{"return": 3.5}``.

        Returns:
            ``np.ndarray`` of shape ``(height, width, 3)``, dtype ``uint8``.
        """
        from matplotlib.colors import to_rgba

        s = _one_battle(state, index)
        cfg = const.cfg
        c, lw = COLORS, self._scale
        ax = self.ax
        if self._map_size != cfg.map_size:
            ax.set_xlim(0.0, cfg.map_size)
            ax.set_ylim(0.0, cfg.map_size)
            ticks = np.arange(0.0, cfg.map_size + 1e-6, 40.0 if cfg.map_size >= 120 else cfg.map_size / 6)
            ax.set_xticks(ticks)
            ax.set_yticks(ticks)
            self._map_size = cfg.map_size
            self.canvas.draw()  # the static part only: dynamic artists are animated
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
            self._legend_region = self.canvas.copy_from_bbox(self._legend_artist.get_window_extent())
            from matplotlib.transforms import Bbox

            top = self.ax.get_window_extent().y1 + 1
            self._header_bbox = Bbox.from_extents(0, top, self.size[0], self.size[1])
            self._header_key = None
            self._blue_key = None

        past = self._past_states(history, index)

        # ---- fire units
        fu = _np(s.fire_unit_pos)  # (F, 2)
        on, dead, known = _np(s.radar_on), _np(s.radar_destroyed), _np(s.fire_unit_known)
        sam_left = _np(s.sam_left)
        for k in range(N_FIRE_UNITS):
            if dead[k]:
                radar = dict(edge=c["destroyed"], ls=":", lw=0.9 * lw, alpha=0.7)
                sam = dict(edge=c["destroyed"], ls=":", lw=0.9 * lw, alpha=0.5)
                mark = dict(color=c["destroyed"], mec=c["wreck"])
                text = f"FU{k} destroyed"
            elif on[k]:
                radar = dict(edge=c["radar_emitting"], face=(0.17, 0.48, 1.0, 0.07), lw=1.0 * lw)
                sam = dict(edge=c["blue"], lw=1.9 * lw)
                mark = dict(color=c["blue"], mec="white")
                text = f"FU{k} emitting · {sam_left[k]} SAM"
            else:
                radar = dict(edge=c["radar_silent"], ls="--", lw=0.9 * lw, alpha=0.9)
                sam = dict(edge=c["radar_silent"], ls="--", lw=1.4 * lw, alpha=0.9)
                mark = dict(color=c["blue"], mec="white")
                text = f"FU{k} silent · {sam_left[k]} SAM"
            self._style_circle(self._radar_circles[k], fu[k], cfg.radar_range, **radar)
            self._style_circle(self._sam_circles[k], fu[k], cfg.sam_range, **sam)
            m = self._fire_unit_marks[k]
            m.set_data([fu[k, 0]], [fu[k, 1]])
            m.set_markerfacecolor(mark["color"])
            m.set_markeredgecolor(mark["mec"])
            label = self._fire_unit_labels[k]
            label.set_position((fu[k, 0] - 3.5, fu[k, 1]))  # west of the unit: blue's rear stays clear
            label.set_text(text)
            label.set_color(c["destroyed"] if dead[k] else c["blue"])
        self._fire_unit_located.set_data(fu[known & ~dead, 0], fu[known & ~dead, 1])

        # ---- strategic targets
        wrecks = []
        for marker, label, pos, destroyed in (
            (self._command_post, self._target_labels[0], _np(s.command_post_pos), bool(s.command_post_destroyed)),
            (self._airport, self._target_labels[1], _np(s.airport_pos), bool(s.airport_destroyed)),
        ):
            marker.set_data([pos[0]], [pos[1]])
            marker.set_markerfacecolor(c["destroyed"] if destroyed else c["blue"])
            marker.set_markeredgecolor("white")
            label.set_position((pos[0], pos[1] - 5.0))
            label.set_color(c["destroyed"] if destroyed else c["blue"])
            if destroyed:
                wrecks.append(pos)
        wrecks.extend(fu[k] for k in range(N_FIRE_UNITS) if dead[k])
        wrecks_arr = np.array(wrecks).reshape(-1, 2)
        self._wrecks_blue.set_data(wrecks_arr[:, 0], wrecks_arr[:, 1])

        # ---- red UAVs
        pos = _np(s.uav_pos)  # (U, 2)
        heading = _np(s.uav_heading)
        alive = _np(s.uav_alive)
        for i in range(N_UAV):
            group = "detect" if i < N_DETECT else "attack"
            color = c[group]
            shape = self._uav_shapes[i]
            shape.set_visible(bool(alive[i]))
            if alive[i]:
                shape.set_xy(self._triangle(pos[i], float(heading[i]), _UAV_LENGTH[group]))
                shape.set_facecolor(color)
            self._style_circle(self._uav_range_circles[i], pos[i], float(const.uav_range[i]),
                               edge=color, ls=":", lw=0.8 * lw, alpha=0.45, visible=bool(alive[i]))
            label = self._uav_labels[i]
            label.set_data([pos[i, 0] + 4.0], [pos[i, 1] + 3.5])
            label.set_visible(bool(alive[i]))  # a wreck is a cross, unlabelled: less clutter
        for a in range(N_ATTACK):
            i = N_DETECT + a
            self._style_circle(self._shoot_circles[a], pos[i], cfg.shoot_range, edge=c["attack"], ls="--",
                               lw=0.8 * lw, alpha=0.4, visible=bool(alive[i]))
        lost = ~alive
        self._uav_wrecks.set_data(pos[lost, 0], pos[lost, 1])
        self._uav_wrecks.set_markerfacecolor("#999999")

        # ---- tracks
        track = self._track_positions(history, past, pos)  # (T+1, U, 2)
        if track.shape[0] >= 2:
            segments = [track[:, i] for i in range(N_UAV)]
            colors = [c["detect"] if i < N_DETECT else c["attack"] for i in range(N_UAV)]
        else:
            segments, colors = [], []
        self._tracks.set_segments(segments)
        self._tracks.set_color(colors)
        self._tracks.set_alpha(0.55)

        # ---- SAM missiles in flight
        active = _np(s.missile_active)  # (F, S)
        mpos = _np(s.missile_pos)[active]  # (n, 2)
        mtarget = _np(s.missile_target)[active]
        self._sams.set_data(mpos[:, 0], mpos[:, 1])
        self._sam_guidance.set_segments([np.stack([mpos[j], pos[mtarget[j]]]) for j in range(len(mpos))])

        # ---- red shots (this step and the last ones, fading) and kills
        segs, seg_colors, kills = [], [], []
        chain = past + [s]  # oldest first
        for age in range(min(_SHOT_TRAIL, len(chain))):
            j = len(chain) - 1 - age
            h, before = chain[j], (chain[j - 1] if j > 0 else None)
            tgt, kill, hpos = _np(h.red_shot_target), _np(h.red_shot_kill), _np(h.uav_pos)
            for a in range(N_ATTACK):
                t = int(tgt[a])
                if t == 0:
                    continue
                if t <= N_FIRE_UNITS:
                    end = fu[t - 1]
                    if before is not None:
                        used_arm = int(before.arm_left[a]) > int(h.arm_left[a])
                    else:  # no earlier state: ARMs go to radars that emit
                        used_arm = bool(h.radar_on[t - 1])
                    color = c["arm"] if used_arm else c["atg"]
                elif t == N_FIRE_UNITS + 1:
                    end, color = _np(s.command_post_pos), c["atg"]
                else:
                    end, color = _np(s.airport_pos), c["atg"]
                segs.append(np.stack([hpos[N_DETECT + a], end]))
                rgba = list(to_rgba(color))
                rgba[3] = (1.0, 0.55, 0.3)[age]
                seg_colors.append(rgba)
                if kill[a] and age < 2:
                    kills.append(end)
        self._shots.set_segments(segs)
        self._shots.set_color(seg_colors if seg_colors else "none")
        kills_arr = np.array(kills).reshape(-1, 2)
        self._kills.set_data(kills_arr[:, 0], kills_arr[:, 1])

        # ---- text
        step = int(s.step)
        self._title.set_text(f"UAV swarm battle — {cfg.name}")
        clock = f"step {step}/{cfg.max_steps} · {step * cfg.dt / 60:.1f} min"
        if info:
            clock += "".join(f" · {k} {float(v):.2f}" for k, v in info.items())
        self._clock.set_text(clock)
        radars_dead = int(dead.sum())
        blue = (f"Blue losses: radars {radars_dead}/{N_FIRE_UNITS} · command post "
                f"{'DESTROYED' if bool(s.command_post_destroyed) else 'intact'} · airport "
                f"{'DESTROYED' if bool(s.airport_destroyed) else 'intact'} · SAMs left {int(sam_left.sum())}")
        red = (f"Red: detect UAVs {int(alive[:N_DETECT].sum())}/{N_DETECT} · attack UAVs "
               f"{int(alive[N_DETECT:].sum())}/{N_ATTACK} · ARM {int(_np(s.arm_left).sum())} · "
               f"ATG {int(_np(s.atg_left).sum())}")
        self._status[0].set_text(blue)
        self._status[1].set_text(red)
        outcome = battle_outcome(s, const)
        badge_color = {"red wins": c["attack"], "blue wins": c["blue"], "in progress": "#444444"}[outcome]
        self._badge.set_text(outcome.upper())
        self._badge.set_color(badge_color)
        self._badge.get_bbox_patch().set_edgecolor(badge_color)

        blue_key = (fu.tobytes(), on.tobytes(), dead.tobytes(), known.tobytes(), sam_left.tobytes(),
                    _np(s.command_post_pos).tobytes(), _np(s.airport_pos).tobytes(),
                    bool(s.command_post_destroyed), bool(s.airport_destroyed))
        if blue_key == self._blue_key:
            self.canvas.restore_region(self._blue_region)
        else:
            self.canvas.restore_region(self._background)
            for artist in self._blue:
                if artist.get_visible():
                    self.fig.draw_artist(artist)
            self._blue_region = self.canvas.copy_from_bbox(self.fig.bbox)
            self._blue_key = blue_key
            self._header_key = None  # the full-frame copy holds no header
        key = (*(t.get_text() for t in self._header), badge_color)
        if key == self._header_key:
            self.canvas.restore_region(self._header_region)
        else:
            for artist in self._header:
                self.fig.draw_artist(artist)
            self._header_region = self.canvas.copy_from_bbox(self._header_bbox)
            self._header_key = key
        for artist in self._red:
            if artist.get_visible():
                self.fig.draw_artist(artist)
        self.canvas.restore_region(self._legend_region)  # the legend stays on top
        frame = np.asarray(self.canvas.buffer_rgba())[..., :3]
        return np.ascontiguousarray(frame)

    @staticmethod
    def _past_states(history, index: int) -> list[BattleState]:
        if history is None or isinstance(history, (np.ndarray, torch.Tensor)):
            return []
        return [_one_battle(h, index) for h in history]

    @staticmethod
    def _track_positions(history, past: list[BattleState], pos: np.ndarray) -> np.ndarray:
        if history is None:
            return pos[None]
        if isinstance(history, (np.ndarray, torch.Tensor)):
            arr = history.detach().cpu().numpy() if isinstance(history, torch.Tensor) else np.asarray(history)
            if arr.ndim != 3 or arr.shape[1:] != (N_UAV, 2):
                raise ValueError(f"history as an array must have shape (T, {N_UAV}, 2), got {tuple(arr.shape)}")
            return np.concatenate([arr.astype(np.float64), pos[None]], 0)
        if not past:
            return pos[None]
        return np.concatenate([np.stack([_np(h.uav_pos) for h in past]), pos[None]], 0)


@functools.lru_cache(maxsize=4)
def _renderer(size: tuple[int, int]) -> BattleRenderer:
    return BattleRenderer(size)


def render_battle(
    state: BattleState,
    const: BattleConstants,
    index: int = 0,
    *,
    history: Sequence[BattleState] | np.ndarray | torch.Tensor | None = None,
    size: tuple[int, int] = (640, 640),
    info: Mapping[str, float] | None = None,
) -> np.ndarray:
    """An RGB frame ``(height, width, 3)`` uint8 of battle ``index`` of ``state``.

    Uses one cached :class:`BattleRenderer` per frame size (not thread-safe; build your own
    :class:`BattleRenderer` per thread). See :class:`BattleRenderer` for what is drawn.

    Args:
        state: a batched :class:`BattleState` (or one battle, ``batch_size=[]``).
        const: the battle constants.
        index: which battle of the batch.
        history: earlier states of that battle, oldest first (for tracks and recent shots), or
            an array ``(T, 7, 2)`` of earlier UAV positions.
        size: ``(width, height)`` in pixels.
        info: extra numbers for the status line, e.g. ``{"return": 3.5}``.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> render_battle(initial_state(const, 4), const, index=2).shape
        (640, 640, 3)
    """
    return _renderer(tuple(int(v) for v in size)).render(state, const, index, history=history, info=info)


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 8.0, *, loop: int = 0) -> Path:
    """Write ``frames`` (each ``(H, W, 3)`` uint8) as an animated GIF.

    Args:
        frames: the frames, all the same shape.
        path: the output file (parent folders are created).
        fps: frames per second.
        loop: how often the animation repeats (0 = forever).

    Returns:
        the path written.

    Examples:
        >>> import numpy as np, tempfile, os
        >>> frames = [np.full((8, 8, 3), v, np.uint8) for v in (0, 128, 255)]
        >>> p = save_gif(frames, os.path.join(tempfile.mkdtemp(), "x.gif"), fps=4)
        >>> p.suffix
        '.gif'
    """
    import imageio.v3 as iio

    if len(frames) == 0:
        raise ValueError("save_gif needs at least one frame")
    if fps <= 0:
        raise ValueError(f"fps={fps!r} must be > 0")
    shape = frames[0].shape
    for k, f in enumerate(frames):
        if f.shape != shape or f.dtype != np.uint8 or f.ndim != 3 or f.shape[-1] != 3:
            raise ValueError(f"frame {k} has shape {f.shape} dtype {f.dtype}; expected {shape} uint8 RGB")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Pillow's GIF writer takes the frame duration in milliseconds.
    iio.imwrite(path, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=loop)
    return path


class EpisodeRecorder:
    """Keeps the states of one battle step by step and renders each with its history.

    Call :meth:`record` after the reset and after every step; it stores a CPU copy of battle
    ``index`` and returns the frame (tracks from all recorded states, shots of the last steps).
    A state whose ``step`` is not larger than the last recorded one starts a new episode (the
    battle was reset), which clears the history.

    Args:
        const: the battle constants.
        index: which battle of the batched states to follow.
        size: frame ``(width, height)`` in pixels.
        keep_frames: keep the frames (for :meth:`save`); set ``False`` to only keep states.

    Examples:
        >>> import torch
        >>> from uavswarm.scenario import ScenarioConfig, initial_state, battle_step, n_random
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> rec = EpisodeRecorder(const, size=(256, 256))
        >>> s = initial_state(const, 2); _ = rec.record(s)
        >>> s, _ = battle_step(s, const, torch.zeros(2, 7), torch.ones(2, 7),
        ...                    torch.zeros(2, 3, dtype=torch.long), torch.rand(2, n_random(const)))
        >>> _ = rec.record(s); len(rec.frames), len(rec.states)
        (2, 2)
    """

    def __init__(self, const: BattleConstants, index: int = 0, *, size: tuple[int, int] = (640, 640),
                 keep_frames: bool = True):
        self.const = const
        self.index = index
        self.size = tuple(int(v) for v in size)
        self.keep_frames = keep_frames
        self.states: list[BattleState] = []
        self.frames: list[np.ndarray] = []
        self._renderer = BattleRenderer(self.size)

    def reset(self) -> None:
        """Forget the recorded states and frames."""
        self.states.clear()
        self.frames.clear()

    def record(self, state: BattleState, info: Mapping[str, float] | None = None) -> np.ndarray:
        """Store battle ``index`` of ``state`` and return its frame.

        Args:
            state: the (batched) state after a reset or a step.
            info: extra numbers for the status line.
        """
        one = _one_battle(state, self.index).clone()
        if self.states and int(one.step) <= int(self.states[-1].step):
            self.reset()
        frame = self._renderer.render(one, self.const, history=self.states, info=info)
        self.states.append(one)
        if self.keep_frames:
            self.frames.append(frame)
        return frame

    def save(self, path: str | Path, fps: float = 8.0, *, hold_last: int = 6) -> Path:
        """Write the recorded frames as a GIF; the last frame is held ``hold_last`` extra frames.

        Args:
            path: the output ``.gif``.
            fps: frames per second.
            hold_last: extra copies of the final frame, so the outcome can be read.
        """
        if not self.frames:
            raise ValueError("no frames recorded (keep_frames=False or record() never called)")
        return save_gif(self.frames + [self.frames[-1]] * hold_last, path, fps=fps)


def event_log_path(gif_path: str | Path) -> Path:
    """Where :func:`record_episode` writes the after-action log of ``gif_path``: beside it,
    ``<stem>.events.jsonl``.

    Examples:
        >>> event_log_path("runs/battle.gif").name
        'battle.events.jsonl'
    """
    gif_path = Path(gif_path)
    return gif_path.with_name(f"{gif_path.stem}.events.jsonl")


def write_event_log(events: Iterable[Mapping[str, Any]], path: str | Path) -> Path:
    r"""Write an after-action log: one JSON object per line, in battle order.

    Each line is one dict of :func:`uavswarm.scenario.describe_events` (``step``, ``type``, the
    names involved, numbers, and a readable ``text``), so the log reads as text
    (``jq -r .text``) and parses line by line.

    Args:
        events: the event dicts, oldest first.
        path: the ``.jsonl`` file (parent folders are created).

    Returns:
        the path written.

    Examples:
        >>> import tempfile, os
        >>> p = write_event_log([{"step": 3, "type": "radar_on", "text": "fire_unit_0 switches its radar on"}],
        ...                     os.path.join(tempfile.mkdtemp(), "b.events.jsonl"))
        >>> p.read_text()
        '{"step": 3, "type": "radar_on", "text": "fire_unit_0 switches its radar on"}\n'
    """
    import json

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        for event in events:
            f.write(json.dumps(dict(event)) + "\n")
    return path


def record_episode(
    env: Any,
    policy: Callable[[Any], Any] | None,
    path: str | Path,
    *,
    index: int = 0,
    max_steps: int | None = None,
    fps: float = 8.0,
    size: tuple[int, int] = (640, 640),
    hold_last: int = 6,
    progress: bool = False,
    return_tensordict: bool = False,
    event_log: bool | None = None,
) -> Path | tuple[Path, Any]:
    """Play one episode of a :class:`~uavswarm.envs.SwarmEnv` and save battle ``index`` as a GIF.

    The episode runs from ``env.reset()`` until battle ``index`` is done (or ``max_steps``
    steps). ``policy`` is any callable mapping the tensordict to one with the actions written
    (a ``TensorDictModule``, e.g. the MADDPG actors); ``None`` takes uniform random actions
    (``env.rand_action``). When the env records events (``SwarmEnv(..., record_events=True)``),
    the battle's after-action log is written beside the GIF (:func:`event_log_path`:
    ``battle.gif`` → ``battle.events.jsonl``, see :func:`write_event_log`), and a closing line
    of ``type`` ``"outcome"`` says how the battle ended.

    Args:
        env: a :class:`~uavswarm.envs.SwarmEnv` (exposing ``battle_state`` and ``const``).
        policy: the policy, or ``None`` for random actions.
        path: the output ``.gif``.
        index: which battle to film.
        max_steps: stop after this many steps even if the battle goes on.
        fps: frames per second of the GIF.
        size: frame ``(width, height)`` in pixels.
        hold_last: extra copies of the final frame.
        progress: show a tqdm bar.
        return_tensordict: also return the last step's ``"next"`` tensordict (its
            ``("episode", k)`` entries hold the battle's outcome).
        event_log: write the after-action log (``None``: when the env records events;
            ``True`` needs an env built with ``record_events=True``).

    Returns:
        the path written (and the last ``"next"`` tensordict if ``return_tensordict``).

    Examples:
        >>> from uavswarm.envs import SwarmEnv  # doctest: +SKIP
        >>> record_episode(SwarmEnv("train-1"), None, "/tmp/battle.gif")  # doctest: +SKIP
        PosixPath('/tmp/battle.gif')
    """
    from torchrl.envs.utils import step_mdp

    for attr in ("battle_state", "const"):
        if not hasattr(env, attr):
            raise TypeError(f"record_episode needs an env exposing `{attr}` (a uavswarm SwarmEnv), got {type(env).__name__}")
    limit = max_steps if max_steps is not None else env.const.cfg.max_steps
    if limit < 1:
        raise ValueError(f"max_steps={max_steps!r} must be >= 1")
    records = bool(getattr(env, "record_events", False))
    if event_log and not records:
        raise ValueError("event_log=True needs an env built with record_events=True")
    log: list[dict] | None = [] if (records if event_log is None else event_log) else None
    recorder = EpisodeRecorder(env.const, index=index, size=size)
    td = env.reset()
    last = td
    recorder.record(env.battle_state, info={"return": 0.0})
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=limit, desc="recording", unit="step")
    with torch.no_grad():
        for _ in range(limit):
            td = env.rand_action(td) if policy is None else policy(td)
            td = env.step(td)
            info = None
            if ("next", "episode", "return") in td.keys(include_nested=True):
                info = {"return": float(td["next", "episode", "return"][index].reshape(-1)[0])}
            recorder.record(env.battle_state, info=info)
            last = td["next"]
            if log is not None:
                from uavswarm.scenario import describe_events

                log += describe_events(last["events"], index, step=int(env.battle_state.step[index]))
            if bar is not None:
                bar.update(1)
            if bool(last["done"][index].any()):
                break
            td = step_mdp(td)
    if bar is not None:
        bar.close()
    written = recorder.save(path, fps=fps, hold_last=hold_last)
    if log is not None:
        state = env.battle_state
        outcome = battle_outcome(state, env.const, index)
        episode = {key: float(last["episode", key][index].reshape(-1)[0]) for key in ("return", "radars_destroyed")}
        log.append({"step": int(state.step[index]), "type": "outcome", "outcome": outcome, **episode,
                    "text": f"{outcome} (return {episode['return']:.2f}, "
                            f"radars destroyed {episode['radars_destroyed']:.0f})"})
        write_event_log(log, event_log_path(written))
    return (written, last) if return_tensordict else written
