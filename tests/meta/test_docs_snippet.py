"""The "compose your own recipe" snippet of the README runs as written and meta-trains ξ."""

import torch

from tests.readme import readme_snippet


def test_compose_snippet_runs_and_moves_the_initialization():
    """Executing the snippet gives two meta-iterations with per-task weights, and ξ leaves its start."""
    code = readme_snippet("## Compose your own recipe")
    assert len([l for l in code.splitlines() if l.strip()]) <= 35  # "a dozen lines" of logic plus imports
    namespace: dict = {}
    torch.manual_seed(0)
    code_before, code_after = code.split("history = meta.train(2)")
    exec(code_before, namespace)
    xi0 = {k: v.detach().clone() for k, v in namespace["learner"].actors.state_dict().items()}
    exec("history = meta.train(2)" + code_after, namespace)
    history = namespace["history"]
    assert len(history) == 2 and {"W_0", "W_1", "query_loss_0"} <= set(history[-1])
    assert abs(history[-1]["W_0"] + history[-1]["W_1"] - 1.0) < 1e-9 and history[-1]["W_0"] != 0.5
    moved = [k for k, v in namespace["learner"].actors.state_dict().items() if not torch.equal(v, xi0[k])]
    assert moved
