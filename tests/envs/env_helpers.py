"""Helpers shared by the environment tests."""

import torch


def random_policy(seed):
    """A seeded random policy in ``[-1, 1]`` (independent of the env's own generator)."""
    gen = torch.Generator().manual_seed(seed)

    def policy(td):
        b = td.batch_size[0]
        td.set(("detect", "action"), torch.rand(b, 4, 2, generator=gen) * 2 - 1)
        td.set(("attack", "action"), torch.rand(b, 3, 8, generator=gen) * 2 - 1)
        return td

    return policy


def env_and_torchrl_merge_twin(**kwargs):
    """``(env, ref, skipped)``: two ``SwarmEnv(**kwargs)``, ``ref`` always merging partial resets
    with TorchRL's own ``EnvBase._reset_proc_data``; ``skipped`` collects what ``env._extra_keys``
    returned at each reset (``None`` where the env took TorchRL's merge too)."""
    from torchrl.envs import EnvBase

    from uavswarm.envs import SwarmEnv

    env, ref = SwarmEnv(**kwargs), SwarmEnv(**kwargs)
    ref._reset_proc_data = lambda td, td_reset: EnvBase._reset_proc_data(ref, td, td_reset)
    skipped = []
    extra_keys = env._extra_keys
    env._extra_keys = lambda *a: skipped.append(extra_keys(*a)) or skipped[-1]
    return env, ref, skipped
