"""Meta-learning layer of uavswarm: MW-MADDPG's meta-weights and meta-trainer (paper §4.2).

The top of the data flow. :class:`MetaWeights` implements the per-task weights of eq. 19–20
with their Adam-like update; :mod:`uavswarm.meta.functional` the functional inner-loop
adaptation (``TensorDict.from_module`` / ``to_module``) and the weighted meta-objective;
:class:`MetaTrainer` runs Algorithm 1 over any module(s), task sampler and per-task losses,
so the MADDPG pieces (or any other TorchRL loss) plug in from a recipe.
:class:`MetaMADDPGTrainer` (:mod:`uavswarm.meta.mw_maddpg`) is that recipe for the battle:
MW-MADDPG, or MAML-MADDPG with uniform weights, over K tasks fixed for the run (the training
scenarios, or layouts drawn once from the task distribution: :mod:`uavswarm.meta.tasks`), each
with its own persistent weight; :func:`meta_test` starts MADDPG from a learned ξ on a test
scenario and :func:`pretrain_maddpg` is the no-meta-learning baseline (on the training scenarios,
or on the ``random`` task distribution: domain randomization). :mod:`uavswarm.meta.compare` names
the comparison's five arms, gives them one learner (:func:`with_learner`) and reports them
(:func:`compare`: means with Student-t 95 % intervals, frames to 50 / 80 % success, Welch's
t-test; :mod:`uavswarm.meta.stats`). See ``docs/meta.md``.
"""

from uavswarm.meta.compare import ARMS, compare, comparison_markdown, learner_config, with_learner
from uavswarm.meta.config import (
    MetaRecipeConfig,
    MetaTestConfig,
    MetaTrainConfig,
    MetaTrainerConfig,
    MetaWeightsConfig,
    TaskConfig,
    load_meta_recipe,
)
from uavswarm.meta.functional import adapt, functional_call, inner_step, params_of, total_loss, weighted_meta_loss
from uavswarm.meta.meta_test import MetaTestResult, meta_test, pretrain_maddpg
from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer, load_initialization
from uavswarm.meta.tasks import LayoutTaskSampler, ScenarioTasks
from uavswarm.meta.trainer import MetaTrainer
from uavswarm.meta.stats import mean_ci, paired_t_test, t_cdf, t_ppf, welch_t_test
from uavswarm.meta.weights import MetaWeights, weight_gradient

__all__ = [
    "ARMS",
    "compare",
    "comparison_markdown",
    "learner_config",
    "mean_ci",
    "paired_t_test",
    "t_cdf",
    "t_ppf",
    "welch_t_test",
    "with_learner",
    "LayoutTaskSampler",
    "MetaMADDPGTrainer",
    "MetaRecipeConfig",
    "MetaTestConfig",
    "MetaTestResult",
    "MetaTrainConfig",
    "MetaTrainer",
    "MetaTrainerConfig",
    "MetaWeights",
    "MetaWeightsConfig",
    "adapt",
    "functional_call",
    "inner_step",
    "load_initialization",
    "load_meta_recipe",
    "meta_test",
    "params_of",
    "pretrain_maddpg",
    "ScenarioTasks",
    "TaskConfig",
    "total_loss",
    "weight_gradient",
    "weighted_meta_loss",
]
