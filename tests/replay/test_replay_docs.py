"""The "drop it into a TorchRL project" snippet of the README runs as written and works."""

import torch

from tests.readme import readme_snippet


def test_snippet_runs_and_its_td_errors_reach_the_sampler():
    """Executed as printed: the batch carries weights, and the sampled slots' TD priorities
    become the td_error written into the batch (+ ε)."""
    code = readme_snippet("## The Reward-TD sampler in any TorchRL project")
    statements = [line for line in code.splitlines() if line.strip() and not line.startswith(("import", "from"))]
    assert len(statements) <= 13  # "a 10-line snippet" plus the wrapped constructor call
    namespace: dict = {}
    torch.manual_seed(0)
    exec(code, namespace)
    batch, rb = namespace["batch"], namespace["rb"]
    assert "priority_weight" in batch.keys() and batch["priority_weight"].shape == (256,)
    stored = rb.sampler.priorities()["td"]
    last = {int(i): float(e) for i, e in zip(batch["index"], batch["td_error"])}
    torch.testing.assert_close(stored[list(last)], torch.tensor(list(last.values())) + 1e-4)
