"""Meta-training tasks of MW-MADDPG: battle layouts, the named ones or draws of the task distribution (§5.1).

In the paper a task differs from another by the positions of blue's command post and SAM
fire units (red starts are fixed). A task here is therefore one pinned
:class:`~uavswarm.scenario.ScenarioConfig`: the ``random`` scenario's task distribution
is sampled once per task with :meth:`ScenarioConfig.sample_task`, which writes the drawn
command post, airport and fire units into a config with ``randomize_layout=False``, so every
battle of that task's env is fought on the same layout. :class:`LayoutTaskSampler` is a
callable ``sampler(K) -> [ScenarioConfig] * K`` with its own seeded generator and
``state_dict``; :class:`ScenarioTasks` gives the named scenarios (the paper's two training
scenarios). :class:`~uavswarm.meta.MetaMADDPGTrainer` calls either once, at the start of a run:
its K tasks stay fixed so that each keeps its own meta-weight ``W_k``.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch

from uavswarm.scenario import ScenarioConfig, scenario_config

__all__ = ["LayoutTaskSampler", "ScenarioTasks"]


class LayoutTaskSampler:
    """Draw batches of K pinned layouts from the task distribution of a scenario.

    Args:
        base: the scenario whose ``random_*`` bounds define the distribution (default: the
            ``random`` scenario); its other settings are shared by every task.
        seed: seed of the sampler's own generator (independent of torch's global RNG).

    Examples:
        >>> sampler = LayoutTaskSampler(seed=0)
        >>> tasks = sampler(2)
        >>> [t.randomize_layout for t in tasks], tasks[0].name
        ([False, False], 'layout-0')
        >>> tasks[0].command_post != tasks[1].command_post
        True
        >>> again = LayoutTaskSampler(seed=0)(2)
        >>> again[1].fire_units == tasks[1].fire_units
        True
    """

    def __init__(self, base: ScenarioConfig | str = "random", *, seed: int = 0) -> None:
        base = scenario_config(base) if isinstance(base, str) else base
        self.base = base
        self.generator = torch.Generator().manual_seed(int(seed))
        self.drawn = 0

    def __call__(self, num_tasks: int) -> list[ScenarioConfig]:
        """``num_tasks`` new layouts (names ``layout-<n>`` count every layout drawn so far)."""
        if isinstance(num_tasks, bool) or not isinstance(num_tasks, int) or num_tasks < 1:
            raise ValueError(f"num_tasks={num_tasks!r} must be an int >= 1")
        tasks = []
        for _ in range(num_tasks):
            tasks.append(self.base.sample_task(self.generator, name=f"layout-{self.drawn}"))
            self.drawn += 1
        return tasks

    def state_dict(self) -> dict[str, Any]:
        """The generator state and the draw counter."""
        return {"generator": self.generator.get_state(), "drawn": self.drawn}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; the next draw is then identical."""
        self.generator.set_state(state["generator"])
        self.drawn = int(state["drawn"])


class ScenarioTasks:
    """A fixed task list: the named scenarios (e.g. the two training scenarios), always the same.

    Args:
        names: scenario names, one per task slot.
        **overrides: ``ScenarioConfig`` fields to change in each (e.g. ``max_steps``).

    Examples:
        >>> [t.name for t in ScenarioTasks(["train-1", "train-2"])(2)]
        ['train-1', 'train-2']
    """

    def __init__(self, names: Sequence[str], **overrides) -> None:
        self.tasks = [scenario_config(n, **overrides) for n in names]

    def __call__(self, num_tasks: int) -> list[ScenarioConfig]:
        if num_tasks != len(self.tasks):
            raise ValueError(f"num_tasks={num_tasks} but {len(self.tasks)} scenarios are configured")
        return list(self.tasks)
