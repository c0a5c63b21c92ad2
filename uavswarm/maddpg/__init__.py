"""MADDPG for the UAV swarm from TorchRL parts (paper §4.1, Algorithm 2).

Layers, bottom up: :mod:`~uavswarm.maddpg.config` (typed Table 3 configs),
:mod:`~uavswarm.maddpg.models` (per-group actors, centralized critics),
:mod:`~uavswarm.maddpg.losses` (``DDPGLoss`` per group with joint-action targets),
:mod:`~uavswarm.maddpg.exploration` (OU noise, the joint policy), :mod:`~uavswarm.maddpg.learner` (optimisers,
target updates, functional loss), :mod:`~uavswarm.maddpg.replay_factory` (the four replay
arms), :mod:`~uavswarm.maddpg.trainer` (collector loop, logging, checkpoints) and
:mod:`~uavswarm.maddpg.evaluation` (Table 4 metrics, random and scripted baselines).
"""

from uavswarm.maddpg.config import (
    ExplorationConfig,
    LoggerConfig,
    MADDPGConfig,
    NetworkConfig,
    RecipeConfig,
    ReplayConfig,
    TrainConfig,
)
from uavswarm.maddpg.evaluation import (
    EvalResult,
    charge_policy_module,
    evaluate,
    random_policy,
    scripted_policy_module,
)
from uavswarm.maddpg.exploration import JointPolicy
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.losses import MADDPGGroupLoss, MADDPGLoss
from uavswarm.maddpg.models import GroupSpec, build_actor, build_critic
from uavswarm.maddpg.trainer import MADDPGTrainer

__all__ = [
    "EvalResult",
    "ExplorationConfig",
    "GroupSpec",
    "JointPolicy",
    "LoggerConfig",
    "MADDPGConfig",
    "MADDPGGroupLoss",
    "MADDPGLearner",
    "MADDPGLoss",
    "MADDPGTrainer",
    "NetworkConfig",
    "RecipeConfig",
    "ReplayConfig",
    "TrainConfig",
    "build_actor",
    "build_critic",
    "charge_policy_module",
    "evaluate",
    "random_policy",
    "scripted_policy_module",
]
