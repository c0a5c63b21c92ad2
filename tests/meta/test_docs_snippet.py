"""The "compose your own recipe" snippet of the README runs as written and meta-trains ξ."""

import re
from pathlib import Path

import torch

DOC = Path(__file__).parents[2] / "README.md"


def _snippet() -> str:
    text = DOC.read_text()
    section = text[text.index("## Compose your own recipe"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_compose_snippet_runs_and_moves_the_initialization():
    """Executing the snippet gives two meta-iterations with per-task weights, and ξ leaves its start."""
    code = _snippet()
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
