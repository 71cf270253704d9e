import pytest

from imanip.continual.metrics import compute_metrics

# Two base skills, then one new skill per step.
STAGES = [
    {"new": ["a", "b"], "learned": ["a", "b"], "success": {"a": 0.8, "b": 0.6}},
    {"new": ["c"], "learned": ["a", "b", "c"], "success": {"a": 0.4, "b": 0.6, "c": 1.0}},
    {"new": ["d"], "learned": ["a", "b", "c", "d"], "success": {"a": 0.2, "b": 0.4, "c": 0.5, "d": 0.9}},
]


def test_old_new_all_as_the_paper_defines_them():
    m = compute_metrics(STAGES)
    assert m["old"][0] is None
    assert m["old"][1] == pytest.approx(0.5)  # a and b after step 1
    assert m["old"][2] == pytest.approx((0.2 + 0.4 + 0.5) / 3)  # a, b, c learned before step 2
    assert m["new"] == pytest.approx([0.7, 1.0, 0.9])
    assert m["all"] == pytest.approx([0.7, 2.0 / 3, 0.5])
    assert m["base"] == pytest.approx(0.7)
    assert m["avg_old"] == pytest.approx((0.5 + 1.1 / 3) / 2)
    assert m["avg_all"] == pytest.approx((2.0 / 3 + 0.5) / 2)


def test_forgetting_and_backward_transfer():
    m = compute_metrics(STAGES)
    assert m["forgetting_per_skill"] == pytest.approx({"a": 0.6, "b": 0.2, "c": 0.5})
    assert m["forgetting"] == pytest.approx(1.3 / 3)
    assert m["bwt_per_skill"] == pytest.approx({"a": -0.6, "b": -0.2, "c": -0.5})
    assert "d" not in m["forgetting_per_skill"]


def test_forward_transfer_against_single_skill_runs():
    m = compute_metrics(STAGES, single_skill={"c": 0.8, "d": 0.9})
    assert m["fwt_per_skill"] == pytest.approx({"c": 0.2, "d": 0.0})


def test_paper_numbers_reproduce_the_average_columns():
    """iManip's B5-5N1 row of the paper: Old/All per step average to 46.8 / 45.5."""
    old = [57.6, 50.7, 45.1, 42.0, 38.7]
    all_ = [56.7, 48.0, 47.5, 39.1, 36.0]
    assert sum(old) / 5 == pytest.approx(46.8, abs=0.05)
    assert sum(all_) / 5 == pytest.approx(45.5, abs=0.05)


def test_bad_matrices_are_refused():
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        compute_metrics([{"new": ["a"], "learned": ["a"], "success": {"a": 56}}])
    with pytest.raises(ValueError, match="no success rate"):
        compute_metrics([{"new": ["a"], "learned": ["a"], "success": {}}])


def test_wilson_intervals_stay_inside_zero_one_and_shrink_with_episodes():
    import pytest

    from imanip.report.intervals import episodes_of, wilson_interval

    lo, hi = wilson_interval(0.0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.32  # 0/10 still allows about 28 %
    lo, hi = wilson_interval(1.0, 25)
    assert hi == 1.0 and 0.85 < lo < 0.88
    lo, hi = wilson_interval(0.4, 25)
    assert lo == pytest.approx(0.234, abs=0.002) and hi == pytest.approx(0.593, abs=0.002)
    assert wilson_interval(0.4, 100)[1] - wilson_interval(0.4, 100)[0] < hi - lo
    assert episodes_of({"config": {"episodes": 10}}) == 10 and episodes_of({}) is None
    with pytest.raises(ValueError, match="episodes"):
        wilson_interval(0.5, 0)
