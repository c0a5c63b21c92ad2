"""Fixtures of the scenario tests (helpers are in ``scenario_helpers``)."""

import pytest

from uavswarm.scenario import BattleConstants, ScenarioConfig


@pytest.fixture
def const():
    return BattleConstants.from_config(ScenarioConfig())
