"""Meta-learning layer of uavswarm: MW-MADDPG's meta-weights and meta-trainer (paper §4.2).

The top of the data flow. :class:`MetaWeights` implements the per-task weights of eq. 19–20
with their Adam-like update; :mod:`uavswarm.meta.functional` the functional inner-loop
adaptation (``TensorDict.from_module`` / ``to_module``) and the weighted meta-objective;
:class:`MetaTrainer` runs Algorithm 1 over any module(s), task sampler and per-task losses,
so the MADDPG pieces (or any other TorchRL loss) plug in from a recipe.
:class:`MetaMADDPGTrainer` (:mod:`uavswarm.meta.mw_maddpg`) is that recipe for the battle:
MW-MADDPG, or MAML-MADDPG with uniform weights, over layouts of the task distribution
(:mod:`uavswarm.meta.tasks`). See ``docs/meta.md``.
"""

from uavswarm.meta.config import (
    MetaRecipeConfig,
    MetaTestConfig,
    MetaTrainConfig,
    MetaTrainerConfig,
    MetaWeightsConfig,
    TaskConfig,
)
from uavswarm.meta.functional import adapt, functional_call, inner_step, params_of, total_loss, weighted_meta_loss
from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer, load_initialization
from uavswarm.meta.tasks import LayoutTaskSampler, ScenarioTasks
from uavswarm.meta.trainer import MetaTrainer
from uavswarm.meta.weights import MetaWeights, weight_gradient

__all__ = [
    "LayoutTaskSampler",
    "MetaMADDPGTrainer",
    "MetaRecipeConfig",
    "MetaTestConfig",
    "MetaTrainConfig",
    "MetaTrainer",
    "MetaTrainerConfig",
    "MetaWeights",
    "MetaWeightsConfig",
    "adapt",
    "functional_call",
    "inner_step",
    "load_initialization",
    "params_of",
    "ScenarioTasks",
    "TaskConfig",
    "total_loss",
    "weight_gradient",
    "weighted_meta_loss",
]
