"""No NaN or infinity crosses an observation mask (uavswarm.scenario.observe): the masks select,
never multiply, in the PyTorch path and in the C kernel alike, so a bad value of one UAV reaches
no observation that must not show it, and both paths still agree bit for bit."""

import pytest
import torch

from uavswarm.scenario import BattleConstants, ScenarioConfig, initial_state, native
from uavswarm.scenario.observe import OBS_DIM, OTHER_DIM, OWN_DIM, STRATEGIC_DIM, observe_and_state_torch

NAN, INF = float("nan"), float("inf")
OTHERS = OWN_DIM + STRATEGIC_DIM  # first column of the other-UAV blocks


def _paths(state, const):
    """The observations and global state of every path that runs here."""
    out = {"torch": observe_and_state_torch(state, const)}
    if native.available():
        got = native.native_observe_and_state(state, const, state.uav_heading.cos(), state.uav_heading.sin())
        assert got is not None
        out["native"] = got
    return out


def _poisoned_state(const, value, *, alive):
    """Four battles; UAV detect_1 (index 1) holds ``value`` in its position, heading, speed and
    last action, and is alive or destroyed."""
    state = initial_state(const, 4)
    state.uav_pos[:, 1] = value
    state.uav_heading[:, 1] = value
    state.uav_speed[:, 1] = value
    state.uav_last_action[:, 1] = value
    state.uav_alive[:, 1] = alive
    return state


@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_a_destroyed_uav_with_bad_values_shows_nowhere(value):
    """A destroyed UAV's block is all zeros for everyone, and its own row too, whatever it holds."""
    const = BattleConstants.from_config(ScenarioConfig())
    state = _poisoned_state(const, value, alive=False)
    outs = _paths(state, const)
    for name, (obs, gstate) in outs.items():
        assert torch.isfinite(obs).all() and torch.isfinite(gstate).all(), name
        assert (obs[:, 1] == 0).all(), name
    if "native" in outs:
        for a, b in zip(outs["torch"], outs["native"]):
            assert torch.equal(a.view(torch.int32), b.view(torch.int32))


def test_a_live_uav_with_nan_reaches_no_other_observation():
    """A live UAV with NaN state sees NaN in its own row only: no other UAV can see it (a NaN
    distance is never within range), so its block in their rows is zeros, not NaN."""
    const = BattleConstants.from_config(ScenarioConfig())
    state = _poisoned_state(const, NAN, alive=True)
    for name, (obs, _) in _paths(state, const).items():
        others = torch.cat((obs[:, :1], obs[:, 2:]), 1)
        assert torch.isfinite(others).all(), name
        assert obs[:, 1, :OTHERS].isnan().any(), name  # its own block shows what it holds


def test_masked_blocks_of_hidden_neighbours_are_zeros():
    """detect_0 and detect_1 start 10 km apart (exactly the detect range): both see each other;
    moved away, each other's block is zeros (with the signs a product by 0 gives) in both paths."""
    const = BattleConstants.from_config(ScenarioConfig())
    state = initial_state(const, 1)
    state.uav_heading[:] = 2.5  # negative cos: masked values give -0.0
    seen = _paths(state, const)
    state.uav_pos[0, 1, 1] += 0.5
    hidden = _paths(state, const)
    block = slice(OTHERS, OTHERS + OTHER_DIM)  # detect_0's view of detect_1 (first other UAV)
    for name in seen:
        assert seen[name][0][0, 0, block][0] == 1.0
        got = hidden[name][0][0, 0, block]
        assert (got == 0).all() and torch.signbit(got).tolist()[3] is True, name
        assert hidden[name][0].shape[-1] == OBS_DIM
