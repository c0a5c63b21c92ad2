"""benchmarks/maddpg_diagnostics.py: the learning probe runs end to end and its records are sound."""

import json

import pytest
import torch

from tests.scripts import ROOT, load_script


def _module():
    return load_script("benchmarks/maddpg_diagnostics.py")


def test_records_every_interval_and_saves_actors(tmp_path):
    diag = _module()
    out = tmp_path / "d" / "smoke"
    records = diag.main(["--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--frames", "256",
                         "--every", "128", "--battles", "4", "--out", str(out), "--save-actors"])
    assert [r["frames"] for r in records] == [0, 128, 256]
    lines = [json.loads(x) for x in (out.parent / "smoke.jsonl").read_text().splitlines()]
    assert lines == records
    for r in records:
        assert sum(r["target"].values()) == pytest.approx(1.0, abs=1e-5)
        assert 0.0 <= r["win"] <= 100.0 and 0.0 <= r["win_forced_cp"] <= 100.0
        assert all(isinstance(r[k], float) for k in ("q", "G", "q0", "G0"))
    actors = torch.load(out.parent / "smoke.actors.256.pt", weights_only=True)
    assert set(actors) == {"detect", "attack"}


def test_forced_target_keeps_motion_and_sets_target():
    diag = _module()
    from uavswarm.envs import SwarmEnv

    env = SwarmEnv(num_envs=3, seed=0)
    td = env.reset()
    torch.manual_seed(0)
    free = env.rand_action(td.clone())
    torch.manual_seed(0)
    forced = diag.ForcedTarget(lambda t: env.rand_action(t), diag.COMMAND_POST)(td.clone())
    assert torch.equal(forced["attack", "action"][..., :2], free["attack", "action"][..., :2])
    assert torch.equal(forced["detect", "action"], free["detect", "action"])
    assert (forced["attack", "action"][..., 2:].argmax(-1) == diag.COMMAND_POST).all()


def test_bad_arguments_are_one_line_errors():
    diag = _module()
    with pytest.raises(SystemExit, match="--every=0 must be positive"):
        diag.main(["--every", "0"])
    with pytest.raises(SystemExit, match="--save-actors needs --out"):
        diag.main(["--save-actors"])


def test_q_and_realised_return_are_measured_on_the_greedy_battles():
    """With a constant critic, Q is that constant; with γ = 0, G is the mean reward of the live
    attack UAVs over the first steps of each battle's first episode, computed here afresh."""
    diag = _module()
    from tensordict.nn import TensorDictModule

    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.config import load_recipe
    from uavswarm.maddpg.trainer import MADDPGTrainer

    trainer = MADDPGTrainer(load_recipe(ROOT / "recipes" / "maddpg_smoke.toml"))

    class Constant(torch.nn.Module):
        def forward(self, state):
            return torch.full((*state.shape[:-1], 3, 2), 0.5)

    trainer.learner.critics["attack"] = TensorDictModule(Constant(), in_keys=["state"],
                                                         out_keys=[("attack", "state_action_value")])
    env = SwarmEnv("train-1", num_envs=4, seed=3, max_steps=30)
    rec = diag.diagnose(trainer, env, seed=3, gamma=0.0)
    assert rec["q"] == pytest.approx(0.5) and rec["q0"] == pytest.approx(0.5)

    env.set_seed(3)
    with torch.no_grad():
        td = env.rollout(31, policy=trainer.policy, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    live = diag.first_episode_mask(done).unsqueeze(-1) & td["attack", "alive"].squeeze(-1)
    reward = td["next", "attack", "reward"].squeeze(-1)
    assert rec["G"] == pytest.approx(float(reward[live].mean()), abs=1e-6)
    assert rec["G0"] == pytest.approx(float(reward[:, 0].mean()), abs=1e-6)
