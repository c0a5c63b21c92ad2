"""Regression guard for the env's speed work: seeded 200-step rollouts of every named scenario
(random actions and the scripted red doctrine, with auto-reset) must keep producing the same
numbers. The reference fingerprints were recorded with the code before the throughput
optimizations (commit cbbd6cd); an optimization that changes any rule, random draw or result
changes them. Each fingerprint is, per output key, the float64 sum over the whole rollout and
the sum weighted by step index (so a shifted event shows too)."""

import pytest
import torch

from uavswarm.envs import SwarmEnv
from uavswarm.scenario import SCENARIO_NAMES

from tests.envs.env_helpers import random_policy

KEYS = [("next", "detect", "observation"), ("next", "attack", "observation"), ("next", "state"),
        ("next", "detect", "reward"), ("next", "attack", "reward"), ("next", "detect", "alive"),
        ("next", "attack", "alive"), ("next", "done"), ("next", "terminated"), ("next", "episode", "win"),
        ("next", "episode", "return")]

REFERENCE = {
    'train-1/random': {
        'detect/observation': (23180.89417785413, 2293133.128673321),
        'attack/observation': (46626.48989818566, 4526322.707437956),
        'state': (28929.03427986287, 2915054.530299427),
        'detect/reward': (25.232604851878477, 2333.0298901610654),
        'attack/reward': (23.009152258159702, 2070.0620661895973),
        'detect/alive': (3200.0, 321600.0),
        'attack/alive': (2400.0, 241200.0),
        'done': (16.0, 2000.0),
        'terminated': (0.0, 0.0),
        'episode/win': (0.0, 0.0),
        'episode/return': (233.15958992764354, 24548.097818065435),
    },
    'train-1/scripted': {
        'detect/observation': (39880.13407453336, 3982759.4346532393),
        'attack/observation': (81872.54210128635, 8253471.922560729),
        'state': (33738.18478963524, 3410362.3348708265),
        'detect/reward': (5.545980094000697, -549.7636562567204),
        'attack/reward': (302.2283404150512, 33518.95578755648),
        'detect/alive': (2509.0, 245520.0),
        'attack/alive': (2350.0, 236540.0),
        'done': (8.0, 862.0),
        'terminated': (8.0, 862.0),
        'episode/win': (5.0, 572.0),
        'episode/return': (715.5896230041981, 80810.65980755538),
    },
    'train-2/random': {
        'detect/observation': (22714.22757476575, 2246233.135062939),
        'attack/observation': (46276.489945869376, 4491147.712230169),
        'state': (28331.367595712174, 2855257.528542282),
        'detect/reward': (25.984320726005535, 2360.1215557659525),
        'attack/reward': (21.46727654193478, 1853.029672504901),
        'detect/alive': (3200.0, 321600.0),
        'attack/alive': (2400.0, 241200.0),
        'done': (16.0, 2000.0),
        'terminated': (0.0, 0.0),
        'episode/win': (0.0, 0.0),
        'episode/return': (228.00139344483614, 23608.050962831825),
    },
    'train-2/scripted': {
        'detect/observation': (34676.03247900307, 3428877.7097510174),
        'attack/observation': (73946.61828502291, 7352479.602019431),
        'state': (30903.16585043515, 3099190.6697665886),
        'detect/reward': (9.875168703496456, 427.34791851229966),
        'attack/reward': (219.98028108663857, 22912.040123299696),
        'detect/alive': (2430.0, 237050.0),
        'attack/alive': (2293.0, 228133.0),
        'done': (8.0, 890.0),
        'terminated': (8.0, 890.0),
        'episode/win': (6.0, 679.0),
        'episode/return': (759.3573819026351, 82911.26557111368),
    },
    'test-1/random': {
        'detect/observation': (25314.22757476575, 2507533.135062939),
        'attack/observation': (48226.489945869376, 4687122.712230169),
        'state': (29892.03437046193, 3010175.5394046325),
        'detect/reward': (20.182754121627795, 1884.1505160276984),
        'attack/reward': (21.243001804810547, 1952.2741101469978),
        'detect/alive': (3200.0, 321600.0),
        'attack/alive': (2400.0, 241200.0),
        'done': (16.0, 2000.0),
        'terminated': (0.0, 0.0),
        'episode/win': (0.0, 0.0),
        'episode/return': (208.5047667566687, 22212.645448530093),
    },
    'test-1/scripted': {
        'detect/observation': (41612.13521362841, 4115913.4440314323),
        'attack/observation': (86772.76942877658, 8662962.044406964),
        'state': (35568.11937046982, 3564206.8448506277),
        'detect/reward': (25.328341005835682, 2456.9345473689027),
        'attack/reward': (363.477649952285, 40717.86551905144),
        'detect/alive': (2524.0, 248519.0),
        'attack/alive': (2336.0, 233928.0),
        'done': (8.0, 948.0),
        'terminated': (8.0, 948.0),
        'episode/win': (8.0, 948.0),
        'episode/return': (766.1539013106376, 80273.47518873587),
    },
    'test-2/random': {
        'detect/observation': (21047.560828626225, 2078733.1270759166),
        'attack/observation': (45026.48988626473, 4365522.706239902),
        'state': (27409.034253636826, 2760576.5276637096),
        'detect/reward': (26.860467321182114, 2407.2915663946187),
        'attack/reward': (19.896941415787296, 1659.8755030422653),
        'detect/alive': (3200.0, 321600.0),
        'attack/alive': (2400.0, 241200.0),
        'done': (16.0, 2000.0),
        'terminated': (0.0, 0.0),
        'episode/win': (0.0, 0.0),
        'episode/return': (218.51933869346976, 22288.053650684655),
    },
    'test-2/scripted': {
        'detect/observation': (28058.515967145562, 2750602.6165668815),
        'attack/observation': (66079.79016595706, 6542782.061765511),
        'state': (28203.31888429448, 2824924.355466252),
        'detect/reward': (11.167548961937428, 505.78627781942487),
        'attack/reward': (248.29656013380736, 26250.815054770093),
        'detect/alive': (2370.0, 231038.0),
        'attack/alive': (2262.0, 224566.0),
        'done': (8.0, 896.0),
        'terminated': (8.0, 896.0),
        'episode/win': (7.0, 828.0),
        'episode/return': (734.4538403227925, 80702.44967000186),
    },
    'random/random': {
        'detect/observation': (23095.796906650135, 2288632.51127947),
        'attack/observation': (46562.666944782664, 4522947.244392567),
        'state': (28940.039336214293, 2933334.47760077),
        'detect/reward': (20.83300222258822, 1873.8377086137825),
        'attack/reward': (20.201828898963868, 1790.5317645760388),
        'detect/alive': (3200.0, 321600.0),
        'attack/alive': (2400.0, 241200.0),
        'done': (16.0, 2000.0),
        'terminated': (0.0, 0.0),
        'episode/win': (0.0, 0.0),
        'episode/return': (206.9689074382186, 21820.384385168552),
    },
    'random/scripted': {
        'detect/observation': (33926.37015930191, 3247764.4053643793),
        'attack/observation': (76371.69383226335, 7516932.621521272),
        'state': (32133.83152819355, 3195160.228022244),
        'detect/reward': (-1.199733842164278, -1011.3857695832849),
        'attack/reward': (413.6447315639816, 57729.576552635524),
        'detect/alive': (2322.0, 219581.0),
        'attack/alive': (2324.0, 233643.0),
        'done': (11.0, 1373.0),
        'terminated': (11.0, 1373.0),
        'episode/win': (9.0, 1236.0),
        'episode/return': (683.5550094451755, 85442.87461355142),
    },
}


def fingerprint(td):
    """Per key: (sum, step-weighted sum) in float64 over a ``(B, T, ...)`` rollout."""
    out = {}
    for key in KEYS:
        v = td[key].to(torch.float64)
        w = torch.arange(1, v.shape[1] + 1, dtype=torch.float64).view(1, -1, *([1] * (v.dim() - 2)))
        out["/".join(key[1:])] = (float(v.sum()), float((v * w).sum()))
    return out


def test_reference_covers_every_scenario():
    """The table has both policies for every scenario name (a new scenario needs its row)."""
    assert set(REFERENCE) == {f"{n}/{k}" for n in SCENARIO_NAMES for k in ("random", "scripted")}


@pytest.mark.parametrize("name", SCENARIO_NAMES)
@pytest.mark.parametrize("kind", ["random", "scripted"])
def test_seeded_rollout_matches_reference(name, kind):
    """A seeded rollout (4 battles, 200 steps, auto-reset) reproduces the recorded numbers."""
    env = SwarmEnv(name, num_envs=4, seed=7, max_steps=50 if kind == "random" else 120)
    # When the references were recorded, the constructor drew the battles before the first
    # reset from the seeded generator (a random layout takes draws); it now puts the generator
    # back, so that seed=7 is set_seed(7). One reset makes the same draw (none for fixed layouts).
    env.reset()
    policy = random_policy(1) if kind == "random" else env.scripted_action
    td = env.rollout(200, policy=policy, break_when_any_done=False)
    got, want = fingerprint(td), REFERENCE[f"{name}/{kind}"]
    assert set(got) == set(want)
    for key, (total, weighted) in want.items():
        assert got[key][0] == pytest.approx(total, rel=1e-6, abs=1e-6), key
        assert got[key][1] == pytest.approx(weighted, rel=1e-6, abs=1e-6), key
    if kind == "scripted":  # the scripted rollouts exercise kills, wins and resets
        assert want["episode/win"][0] > 0 and want["done"][0] > 0
