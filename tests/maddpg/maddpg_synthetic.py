"""Synthetic joint transitions with the env contract's keys and shapes (docs/interfaces.md)."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from uavswarm.maddpg.models import GroupSpec

GROUPS = {"detect": GroupSpec(4, 10, 2), "attack": GroupSpec(3, 12, 6)}
STATE_DIM = 20


def make_batch(batch: int = 32, seed: int = 0, groups=GROUPS, state_dim: int = STATE_DIM) -> TensorDict:
    """A random joint minibatch: root obs/action/state, and reward/done/terminated under next."""
    g = torch.Generator().manual_seed(seed)

    def group_td(spec: GroupSpec, nxt: bool) -> TensorDict:
        n = spec.n_agents
        d = {
            "observation": torch.randn(batch, n, spec.obs_dim, generator=g),
            "alive": torch.ones(batch, n, 1, dtype=torch.bool),
        }
        if nxt:
            d["reward"] = torch.randn(batch, n, 1, generator=g)
            d["done"] = torch.zeros(batch, n, 1, dtype=torch.bool)
            d["terminated"] = torch.zeros(batch, n, 1, dtype=torch.bool)
        else:
            d["action"] = torch.rand(batch, n, spec.action_dim, generator=g) * 2 - 1
        return TensorDict(d, [batch, n])

    nxt = TensorDict(
        {"state": torch.randn(batch, state_dim, generator=g), **{k: group_td(s, True) for k, s in groups.items()}},
        [batch],
    )
    return TensorDict(
        {"state": torch.randn(batch, state_dim, generator=g), **{k: group_td(s, False) for k, s in groups.items()}, "next": nxt},
        [batch],
    )


def action_specs(groups=GROUPS):
    return {k: Bounded(-1, 1, (s.n_agents, s.action_dim)) for k, s in groups.items()}


EPISODE_FIELDS = ("win", "command_post_destroyed", "airport_destroyed", "radars_destroyed",
                  "detect_alive", "attack_alive", "return")


def make_contract_env(num_envs: int = 4, episode_len=5, seed: int = 0, device="cpu", outcome_table=None):
    """A tiny TorchRL env with SwarmEnv's contract keys (docs/interfaces.md), for loop tests.

    Dynamics: observations are random; the per-UAV reward is ``-|a_0 - o_0|`` (learnable: the
    best action copies observation column 0); a battle lasts ``episode_len`` steps (an int,
    or one length per env) and is "won" when the mean per-UAV reward beat -0.5.

    With ``outcome_table`` ``(num_envs, K, len(EPISODE_FIELDS))`` the ``("episode", ...)``
    values at the k-th ``done`` of env e are ``outcome_table[e, k]`` (scripted outcomes,
    for evaluation tests); before ``done`` they hold deliberately wrong running values.
    """
    from torchrl.data import Binary, Composite, Unbounded
    from torchrl.envs import EnvBase

    groups = GROUPS
    state_dim = STATE_DIM
    lengths = torch.as_tensor(episode_len).expand(num_envs).clone()

    class _Env(EnvBase):
        def __init__(self):
            super().__init__(batch_size=torch.Size([num_envs]), device=device)
            self.group_map = {g: [f"{g}_{i}" for i in range(s.n_agents)] for g, s in groups.items()}
            B = num_envs
            obs = {}
            for g, s in groups.items():
                obs[g] = Composite(
                    observation=Unbounded((B, s.n_agents, s.obs_dim)),
                    alive=Binary(n=1, shape=(B, s.n_agents, 1), dtype=torch.bool),
                    shape=(B, s.n_agents),
                )
            episode = Composite({k: Unbounded((B, 1)) for k in EPISODE_FIELDS}, shape=(B,))
            self.observation_spec = Composite(**obs, state=Unbounded((B, state_dim)), episode=episode, shape=(B,))
            self.action_spec = Composite(
                {g: Composite(action=Bounded(-1, 1, (B, s.n_agents, s.action_dim)), shape=(B, s.n_agents))
                 for g, s in groups.items()}, shape=(B,))
            self.reward_spec = Composite(
                {g: Composite(reward=Unbounded((B, s.n_agents, 1)), shape=(B, s.n_agents)) for g, s in groups.items()},
                shape=(B,))
            done = {}
            for g, s in groups.items():
                done[g] = Composite(
                    done=Binary(n=1, shape=(B, s.n_agents, 1), dtype=torch.bool),
                    terminated=Binary(n=1, shape=(B, s.n_agents, 1), dtype=torch.bool),
                    shape=(B, s.n_agents))
            self.done_spec = Composite(
                **done,
                done=Binary(n=1, shape=(B, 1), dtype=torch.bool),
                terminated=Binary(n=1, shape=(B, 1), dtype=torch.bool),
                truncated=Binary(n=1, shape=(B, 1), dtype=torch.bool),
                shape=(B,))
            self.t = torch.zeros(B, dtype=torch.long)
            self.ret = torch.zeros(B)
            self.battles = torch.zeros(B, dtype=torch.long)  # completed battles per env
            self.rng = torch.Generator().manual_seed(seed)
            self.obs = self._draw()

        def _draw(self):
            return {g: torch.rand(num_envs, s.n_agents, s.obs_dim, generator=self.rng) * 2 - 1 for g, s in groups.items()}

        def _obs_td(self, done=None):
            B = num_envs
            td = {g: TensorDict({"observation": self.obs[g], "alive": torch.ones(B, s.n_agents, 1, dtype=torch.bool)}, [B, s.n_agents])
                  for g, s in groups.items()}
            state = torch.cat([self.obs[g][..., 0] for g in groups], -1)
            state = torch.nn.functional.pad(state, (0, state_dim - state.shape[-1]))
            ended = (self.t >= lengths).float()
            win = (self.ret / (lengths * 7) > -0.5).float() * ended
            values = torch.stack([win, win, torch.zeros(B), torch.zeros(B), torch.full((B,), 4.0),
                                  torch.full((B,), 3.0), self.ret.clone()], -1)  # (B, F)
            if outcome_table is not None:
                k = self.battles.clamp(max=outcome_table.shape[1] - 1)
                scripted = outcome_table[torch.arange(B), k].to(values.dtype)  # (B, F)
                running = torch.full_like(values, -99.0)
                mask = done if done is not None else torch.zeros(B, dtype=torch.bool)
                values = torch.where(mask[:, None], scripted, running)
            ep = TensorDict({k: values[:, i: i + 1] for i, k in enumerate(EPISODE_FIELDS)}, [B])
            return TensorDict({**td, "state": state, "episode": ep}, [B])

        def _reset(self, td):
            mask = td.get("_reset").squeeze(-1) if td is not None and "_reset" in td.keys() else torch.ones(num_envs, dtype=torch.bool)
            new = self._draw()
            for g in groups:
                self.obs[g] = torch.where(mask[:, None, None], new[g], self.obs[g])
            self.t = torch.where(mask, 0, self.t)
            self.ret = torch.where(mask, 0.0, self.ret)
            out = self._obs_td()
            B = num_envs
            for g, s in groups.items():
                out[g]["done"] = torch.zeros(B, s.n_agents, 1, dtype=torch.bool)
                out[g]["terminated"] = torch.zeros(B, s.n_agents, 1, dtype=torch.bool)
            out["done"] = torch.zeros(B, 1, dtype=torch.bool)
            out["terminated"] = torch.zeros(B, 1, dtype=torch.bool)
            out["truncated"] = torch.zeros(B, 1, dtype=torch.bool)
            return out

        def _step(self, td):
            B = num_envs
            rewards = {g: -(td[g, "action"][..., :1] - self.obs[g][..., :1]).abs() for g in groups}
            self.ret = self.ret + sum(r.sum((1, 2)) for r in rewards.values())
            self.t = self.t + 1
            self.obs = self._draw()
            done1 = self.t >= lengths
            out = self._obs_td(done1)
            self.battles = self.battles + done1.long()
            done = done1[:, None]
            for g, s in groups.items():
                out[g]["reward"] = rewards[g]
                out[g]["done"] = done[:, None].expand(B, s.n_agents, 1).clone()
                out[g]["terminated"] = done[:, None].expand(B, s.n_agents, 1).clone()
            out["done"] = done
            out["terminated"] = done.clone()
            out["truncated"] = torch.zeros(B, 1, dtype=torch.bool)
            return out

        def _set_seed(self, seed):
            self.rng.manual_seed(seed)
            self.battles.zero_()

    return _Env()
