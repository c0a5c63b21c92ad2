"""uavswarm: MW-MADDPG for a collaborative UAV swarm, built from TorchRL parts.

The package is layered the way data flows: ``scenario`` (the battle as pure tensor functions)
→ ``envs`` (TorchRL and PettingZoo faces, rendering) → ``replay`` (Reward-TD prioritized
sampler and forgetting writer) → ``maddpg`` (actors, critics, losses, the off-policy loop)
→ ``meta`` (meta-weights and the meta-trainer). Subpackages are imported on demand.
"""

__version__ = "0.1.0"
