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
