"""benchmarks/gate_probe.py: the gate probe runs end to end from one checkpoint, and its variants really set the actor step."""

import argparse

import pytest

from tests.scripts import ROOT, load_script


def _module():
    return load_script("benchmarks/gate_probe.py")


def _gated_smoke(tmp_path):
    text = (ROOT / "recipes" / "maddpg_smoke.toml").read_text()
    text = text.replace('name = "maddpg_smoke"', 'name = "gated_smoke"').replace(
        "eval_every = 4\n", "eval_every = 1\neval_seed = 77\nrevert_margin = 10.0\n")
    path = tmp_path / "gated_smoke.toml"
    path.write_text(text)
    return path


def test_variant_parsing():
    probe = _module()
    assert probe.parse_variant("1:1e-5") == (1, 1e-5)
    for bad in ("2", "0:1e-4", "2:-1", "x:1e-4"):
        with pytest.raises(argparse.ArgumentTypeError, match="EVERY:LR"):
            probe.parse_variant(bad)


def test_probe_runs_from_one_checkpoint_and_holds_the_variant_lr(tmp_path, capsys, monkeypatch):
    probe = _module()
    recipe = _gated_smoke(tmp_path)
    ckpt = tmp_path / "start"
    seen = []
    real = probe.run_variant

    def spy(recipe_, scenario, checkpoint, every, lr, minutes, battles):
        line = real(recipe_, scenario, checkpoint, every, lr, minutes, battles)
        seen.append(line)
        return line

    monkeypatch.setattr(probe, "run_variant", spy)
    # each variant runs at least one gate; --win 0: the first gate evaluation makes the incumbent
    assert probe.main(["--recipe", str(recipe), "--win", "0", "--checkpoint", str(ckpt), "--minutes", "0",
                       "--variant", "1:3e-6", "--perturb", "--sigmas", "1e-3", "--draws", "1", "--battles", "4"]) == 0
    out = capsys.readouterr().out
    assert ckpt.exists() and "incumbent:" in out and "| attack |" in out and "| detect |" in out
    assert len(seen) == 1 and seen[0].startswith("| 1 | 3e-06 | 1 |")
    # reusing the checkpoint does not train a new start
    assert probe.main(["--recipe", str(recipe), "--checkpoint", str(ckpt), "--no-variants"]) == 0
    assert "incumbent:" not in capsys.readouterr().out


def test_variant_lr_survives_a_restore(tmp_path):
    """The variant's actor lr is the one in effect after a rejection restores the incumbent."""
    probe = _module()
    from uavswarm.maddpg.config import load_recipe

    recipe = load_recipe(_gated_smoke(tmp_path))
    recipe = recipe.replace(logger=recipe.logger.replace(backend="none"),
                            train=recipe.train.replace(checkpoint_every=0, progress_bar=False))
    ckpt = tmp_path / "start"
    probe.first_win(recipe, "train-1", 0.0, ckpt, 5.0)
    trainer = probe._trainer(recipe, "train-1")
    trainer.load_checkpoint(ckpt)
    for group in (*trainer.learner.actor_optimizer.param_groups, *trainer.incumbent["actor_optimizer"]["param_groups"]):
        group["lr"] = 3e-6
    from tests.maddpg.test_trainer import _result

    trainer.gate(_result(100.0))  # a new best
    assert trainer.gate(_result(0.0))  # rejected: restored
    assert {g["lr"] for g in trainer.learner.actor_optimizer.param_groups} == {3e-6}


def test_drift_trains_candidates_from_the_incumbent_and_reports_them(tmp_path, capsys):
    """--drift: one row per 2 iterations and rate; with actor lr 0 the candidate acts exactly as the
    incumbent (no shift, no changed target, the same success on the shared battles)."""
    probe = _module()
    recipe = _gated_smoke(tmp_path)
    ckpt = tmp_path / "start"
    assert probe.main(["--recipe", str(recipe), "--win", "0", "--checkpoint", str(ckpt), "--no-variants", "--drift",
                       "--drift-lrs", "1e-2", "0", "--drift-iterations", "2", "--drift-battles", "3"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 0.01 |") or line.startswith("| 0 |")]
    assert len(rows) == 2
    frozen = rows[1].strip("|").split("|")
    assert frozen[2].strip() == frozen[3].strip()  # incumbent % == candidate %
    assert "detect +0.000 / +0.000" in frozen[4].replace("-0.000", "+0.000") and frozen[5].strip() == "0.0"
    assert frozen[6].strip() == frozen[7].strip()  # the same team reward too
    moved = rows[0].strip("|").split("|")
    assert "+0.000 / +0.000 · attack +0.000 / +0.000" not in moved[4].replace("-0.000", "+0.000")


def test_drift_arguments_are_checked():
    probe = _module()
    with pytest.raises(SystemExit):
        probe.main(["--drift", "--drift-iterations", "1", "--no-variants"])


def test_heads_scores_each_part_of_the_candidate_on_the_same_battles(tmp_path, capsys):
    """--heads: with actor lr 0 every spliced policy is the incumbent, so all five score alike;
    spliced_policy takes each part from the named source."""
    import torch

    probe = _module()
    recipe = _gated_smoke(tmp_path)
    ckpt = tmp_path / "start"
    assert probe.main(["--recipe", str(recipe), "--win", "0", "--checkpoint", str(ckpt), "--no-variants", "--heads",
                       "--drift-lrs", "0", "--drift-iterations", "2", "--drift-battles", "3"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| 0 |")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")][2:]
    assert len(cells) == len(probe.HEAD_SWAPS) and len(set(cells)) == 1
    noisy = [line for line in out.splitlines() if line.startswith("with the collection noise")]
    assert len(noisy) == 3  # lr 0: the candidate is the incumbent, also with noise
    assert all(line.split("incumbent ")[1].split(" %")[0] == line.split("candidate ")[1].split(" %")[0] for line in noisy)

    from uavswarm.maddpg.config import load_recipe
    from uavswarm.maddpg.models import MOTION_DIM

    trainer = probe._trainer(load_recipe(recipe).replace(logger=load_recipe(recipe).logger.replace(backend="none")), "train-1")
    inc = trainer.learner.actors
    cand = probe.copy.deepcopy(inc)
    with torch.no_grad():
        for p in cand.parameters():
            p.add_(0.5)
    td = trainer.env.reset()
    act = {name: probe.spliced_policy(inc, cand, swaps)(td.clone()) for name, swaps in probe.HEAD_SWAPS.items()}
    a_inc = {g: inc[g](td.clone())[g, "action"] for g in inc}
    a_cand = {g: cand[g](td.clone())[g, "action"] for g in inc}
    assert torch.equal(act["incumbent"]["attack", "action"], a_inc["attack"])
    assert torch.equal(act["candidate"]["detect", "action"], a_cand["detect"])
    motion = act["candidate's attack motion"]["attack", "action"]
    assert torch.equal(motion[..., :MOTION_DIM], a_cand["attack"][..., :MOTION_DIM])
    assert torch.equal(motion[..., MOTION_DIM:], a_inc["attack"][..., MOTION_DIM:])
    assert torch.equal(act["candidate's attack motion"]["detect", "action"], a_inc["detect"])
    targets = act["candidate's attack targets"]["attack", "action"]
    assert torch.equal(targets[..., MOTION_DIM:], a_cand["attack"][..., MOTION_DIM:])
    assert torch.equal(act["candidate's detect actor"]["detect", "action"], a_cand["detect"])
    assert torch.equal(act["candidate's detect actor"]["attack", "action"], a_inc["attack"])


def test_climb_trains_another_gate_from_the_incumbent_and_compares_it_with_the_start(tmp_path, capsys):
    """--climb with the line-search gate: one row per 8 gates and at the end; the starting
    incumbent's score is the same in every row (the same shared battles)."""
    probe = _module()
    recipe = _gated_smoke(tmp_path)
    line = tmp_path / "line_smoke.toml"
    line.write_text(recipe.read_text().replace('name = "gated_smoke"', 'name = "line_smoke"').replace(
        "revert_margin = 10.0\n", 'revert_margin = 10.0\ngate_rule = "line"\ngate_snapshots = [1, 2]\n'))
    ckpt = tmp_path / "start"
    assert probe.main(["--recipe", str(recipe), "--win", "0", "--checkpoint", str(ckpt), "--no-variants",
                       "--climb", "9", "--climb-recipe", str(line), "--climb-battles", "3"]) == 0
    out = capsys.readouterr().out
    rows = [line.strip("|").split("|") for line in out.splitlines() if line.startswith("| 8 |") or line.startswith("| 9 |")]
    assert len(rows) == 2 and "# climb: line_smoke" in out
    assert rows[0][1] == rows[1][1]  # the start, on the same battles
    with pytest.raises(SystemExit):
        probe.main(["--climb", "-1", "--no-variants"])
