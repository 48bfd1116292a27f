"""The two conditioning protocols of the baselines (editmp/baselines/base.py): "via" and "paper".

Small seeded demonstration sets made here (generate_demos, 8 each) and short fits: seconds.
"""

import pickle

import numpy as np
import pytest

from editmp.baselines import PROTOCOLS, check_protocol, conditioning, protocols_agree
from editmp.baselines.gamp import GAMPBaseline, GAMPConfig, condition_vector
from editmp.baselines.kmp import KMPBaseline
from editmp.baselines.promp import AdaptProMPBaseline, DMPBaseline, ProMPBaseline
from editmp.baselines.rrt import RRTConnectBaseline
from editmp.demos import generate_demos
from editmp.tasks import get_task
from safety import InvalidInputError

TEST_SEED = 300000
TINY_GAMP = GAMPConfig(steps=20, hidden=16, batch=8, candidates=4)


@pytest.fixture(scope="module")
def demos():
    cache = {}

    def get(task):
        if task not in cache:
            cache[task] = generate_demos(task, 8, "high", seed=7)[0]
        return cache[task]

    return get


@pytest.mark.parametrize("task", ["avoid", "chair", "rectangle"])
def test_paper_protocol_gives_start_and_target_only(task):
    t = get_task(task)
    for i in range(4):  # seeded scenes of the test distribution
        scene = t.sample_scene("high", TEST_SEED + i)
        via, paper = conditioning(scene), conditioning(scene, protocol="paper")
        assert (via.protocol, paper.protocol) == ("via", "paper")
        for field in ("start_q", "goal_q", "start_xyz", "goal_xyz", "ve", "tcp", "rotation"):
            np.testing.assert_array_equal(getattr(via, field), getattr(paper, field))
        assert via.obstacles == paper.obstacles
        if task == "rectangle":  # the target is the rectangle: its points in both protocols
            assert protocols_agree(task) and len(paper.via) == len(via.via) == 6
            for (pa, xa), (pb, xb) in zip(via.via, paper.via):
                assert pa == pb
                np.testing.assert_array_equal(xa, xb)
        else:
            assert not protocols_agree(task)
            assert len(via.via) == len(via.via_q) == 1
            assert paper.via == () and paper.via_q == ()


def test_bad_protocol_is_a_typed_error_naming_the_field():
    scene = get_task("avoid").sample_scene("high", TEST_SEED)
    assert PROTOCOLS == ("via", "paper") and check_protocol("paper") == "paper"
    for bad in ("Paper", "", None, 1):
        with pytest.raises(InvalidInputError) as e:
            conditioning(scene, protocol=bad)
        assert e.value.field == "protocol"
    for make in (lambda p: ProMPBaseline(protocol=p), lambda p: AdaptProMPBaseline(protocol=p),
                 lambda p: KMPBaseline(protocol=p), lambda p: GAMPBaseline(protocol=p)):
        with pytest.raises(InvalidInputError) as e:
            make("nope")
        assert e.value.field == "protocol" and "paper" in str(e.value)
    with pytest.raises(InvalidInputError, match="protocol"):
        ProMPBaseline().with_protocol("nope")


def test_which_methods_take_via_points():
    assert ProMPBaseline.takes_via and AdaptProMPBaseline.takes_via and KMPBaseline.takes_via
    assert GAMPBaseline.takes_via and GAMPBaseline.fit_takes_via
    assert not (ProMPBaseline.fit_takes_via or AdaptProMPBaseline.fit_takes_via or KMPBaseline.fit_takes_via)
    for cls in (DMPBaseline, RRTConnectBaseline):
        assert not cls.takes_via and cls().protocol is None
        m = cls()
        assert m.with_protocol("paper") is m  # the same movement under both


@pytest.mark.parametrize("make", [lambda: ProMPBaseline(learning="regression", protocol="paper"),
                                  lambda: AdaptProMPBaseline(learning="regression", protocol="paper"),
                                  lambda: KMPBaseline(n_components=4, n_iter=5, protocol="paper"),
                                  lambda: GAMPBaseline(TINY_GAMP, protocol="paper")],
                         ids=["ProMP", "AdaptProMP", "KMP", "GAMP"])
def test_protocol_survives_pickling_and_shows_in_repr(demos, make):
    m = make().fit(demos("avoid"))
    assert "protocol='paper'" in repr(m)
    back = pickle.loads(pickle.dumps(m))
    assert back.protocol == "paper" and "protocol='paper'" in repr(back)
    scene = get_task("avoid").sample_scene("high", TEST_SEED + 1)
    np.testing.assert_allclose(back.generate(scene), m.generate(scene), atol=1e-12)


def test_with_protocol_switches_a_fitted_promp_and_kmp(demos):
    scene = get_task("avoid").sample_scene("high", TEST_SEED + 2)
    for m in (ProMPBaseline(learning="regression").fit(demos("avoid")),
              KMPBaseline(n_components=4, n_iter=5).fit(demos("avoid"))):
        other = m.with_protocol("paper")
        assert other is not m and other.protocol == "paper" and m.protocol == "via"
        assert m.with_protocol("via") is m
        fresh = type(m)(**({"learning": "regression"} if isinstance(m, ProMPBaseline) else
                           {"n_components": 4, "n_iter": 5}), protocol="paper").fit(demos("avoid"))
        np.testing.assert_allclose(other.generate(scene), fresh.generate(scene), atol=1e-9)
    kmp = KMPBaseline(n_components=4, n_iter=5).fit(demos("avoid"))
    assert len(kmp.desired_points(conditioning(scene, kmp.mean_demo_, "paper"))) == 2
    assert len(kmp.desired_points(conditioning(scene, kmp.mean_demo_, "via"))) == 3


def test_gamp_conditions_fit_and_generate_on_its_protocol(demos):
    d = demos("avoid")
    via = GAMPBaseline(TINY_GAMP).fit(d)
    paper = GAMPBaseline(TINY_GAMP, protocol="paper").fit(d)
    # the condition vector loses the via-point's xyz (3 numbers) under "paper", in fit and generate
    assert via.c_mean_.shape[0] == paper.c_mean_.shape[0] + 3
    scene = get_task("avoid").sample_scene("high", TEST_SEED)
    assert condition_vector(conditioning(scene, via.mean_demo_, "paper")).shape == paper.c_mean_.shape
    assert paper.generate(scene).shape == (8, 6)
    with pytest.raises(InvalidInputError, match="fitted with"):
        via.with_protocol("paper")  # its fit depends on the protocol: fit it again
    assert GAMPBaseline(TINY_GAMP).with_protocol("paper").protocol == "paper"  # unfitted: fine
    rect = GAMPBaseline(TINY_GAMP).fit(demos("rectangle"))
    assert rect.with_protocol("paper").protocol == "paper"  # the rectangle's protocols agree
