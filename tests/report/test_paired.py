import json
import math

import pytest

from imanip.files import DataFileError
from imanip.report.compare import load_run
from imanip.report.paired import paired_comparison, paired_difference, paired_table

T, F = True, False
# Ten episodes: 3 both succeed, 4 only A, 1 only B, 2 neither.
A10 = [T, T, T, T, T, T, T, F, F, F]
B10 = [T, T, T, F, F, F, F, T, F, F]


def _outcomes(flags, seeds=None, variation=None):
    seeds = list(range(100, 100 + len(flags))) if seeds is None else seeds
    rec = dict(seed=seeds, success=list(flags), keyframes=[3] * len(flags), reason=[None] * len(flags))
    if variation is not None:
        rec["variation"] = variation
    return rec


def _stage(new, learned, episodes):
    """A stage record whose rates agree with its per-episode outcomes."""
    outcomes = {k: v if isinstance(v, dict) else _outcomes(v) for k, v in episodes.items()}
    success = {k: sum(o["success"]) / len(o["success"]) for k, o in outcomes.items()}
    return dict(new=new, learned=learned, success=success, outcomes=outcomes)


def _run(folder, method, seed, stages, scenario="B2-1N1", skills=("a", "b", "c")):
    folder.mkdir(parents=True, exist_ok=True)
    doc = dict(scenario=scenario, method=method, seed=seed, skills=list(skills), stages=stages)
    (folder / "results.json").write_text(json.dumps(doc))
    return folder


def _row(result, stage, skill, a=None):
    rows = [r for r in result["rows"] if r["stage"] == stage and r["skill"] == skill and (a is None or r["a"] == a)]
    assert len(rows) == 1, result["rows"]
    return rows[0]


# -- paired_difference ----------------------------------------------------------------------

def test_four_a_only_and_one_b_only_in_ten_pairs():
    r = paired_difference(A10, B10)
    assert (r["n"], r["a_only"], r["b_only"]) == (10, 4, 1)
    assert r["rate_a"] == pytest.approx(0.7) and r["rate_b"] == pytest.approx(0.4)
    assert r["diff"] == pytest.approx(0.3)
    # d = four 1s, one -1, five 0s: sample variance 4.1 / 9
    se = math.sqrt(4.1 / 9 / 10)
    assert r["ci_method"] == "wald"
    assert r["ci"] == pytest.approx([0.3 - 1.96 * se, 0.3 + 1.96 * se])
    assert r["ci"] == pytest.approx([-0.1183, 0.7183], abs=1e-4)
    assert r["mcnemar_p"] == pytest.approx(0.375)  # 2 * P(X <= 1 | 5, 1/2) = 2 * 6 / 32


def test_mcnemar_is_exact_and_two_sided():
    a = [T] * 10 + [F] * 2 + [T] * 3
    b = [F] * 10 + [T] * 2 + [T] * 3
    assert paired_difference(a, b)["mcnemar_p"] == pytest.approx(2 * (1 + 12 + 66) / 4096)
    assert paired_difference(b, a)["mcnemar_p"] == pytest.approx(2 * (1 + 12 + 66) / 4096)
    assert paired_difference([T, F], [F, T])["mcnemar_p"] == 1.0  # 2 * 3/4 caps at 1


def test_no_discordant_pairs_gives_p_one_and_an_interval_with_width():
    r = paired_difference([T] * 5 + [F] * 5, [T] * 5 + [F] * 5)
    assert r["diff"] == 0.0 and (r["a_only"], r["b_only"]) == (0, 0) and r["mcnemar_p"] == 1.0
    # Newcombe 10: Wilson half-width of 5/10 is 0.26341; corrected phi = (25 - 5) / 25 = 0.8,
    # so each side is 0.26341 * sqrt(2 - 2 * 0.8).
    assert r["ci_method"] == "newcombe"
    assert r["ci"] == pytest.approx([-0.16659, 0.16659], abs=1e-4)
    # All succeed: phi is 0 (an empty margin) and each side is 1 - Wilson's lower bound of 10/10.
    r = paired_difference([T] * 10, [T] * 10)
    assert r["ci"] == pytest.approx([-0.27751, 0.27751], abs=1e-4) and r["rate_a"] == 1.0


def test_newcombe_interval_matches_a_published_example():
    """Cavo et al. (2012), 59 / 6 / 16 / 80: -6.2 (-11.9 to -0.5) in Fagerland, Lydersen and Laake's
    Statistical Analysis of Contingency Tables, ch. 8."""
    from imanip.report.paired import _newcombe

    assert _newcombe(59, 6, 16, 80, z=1.959964) == pytest.approx((-0.1186, -0.0046), abs=1e-4)


def test_all_pairs_for_a_keep_the_interval_inside_minus_one_one():
    r = paired_difference([T] * 10, [F] * 10)
    assert r["diff"] == 1.0 and r["ci_method"] == "newcombe"
    assert r["ci"] == pytest.approx([1 - math.sqrt(2) * 0.27751, 1.0], abs=1e-4)
    assert r["mcnemar_p"] == pytest.approx(2 / 1024)


def test_bad_pairs_are_refused():
    with pytest.raises(ValueError, match="3 and 2 episodes"):
        paired_difference([T, F, T], [T, F])
    with pytest.raises(ValueError, match="no paired episodes"):
        paired_difference([], [])
    with pytest.raises(ValueError, match=r"b\[1\] must be a success flag"):
        paired_difference([T, F], [T, 0.5])


# -- paired_comparison ----------------------------------------------------------------------

def test_episodes_pair_by_seed_in_any_order_and_only_on_shared_seeds(tmp_path):
    # A: 0 F, 1 T, 2 T, 3 T, 4 F; B: 0 F, 1 T, 2 F and seeds 5, 6 that A never ran.
    a = _outcomes([T, T, F, T, F], seeds=[3, 1, 0, 2, 4])
    b = _outcomes([F, F, T, T, T], seeds=[2, 0, 1, 5, 6])
    ra = _run(tmp_path / "a", "imanip", 0, [_stage(["a"], ["a"], {"a": a})], skills=["a"])
    rb = _run(tmp_path / "b", "tib", 0, [_stage(["a"], ["a"], {"a": b})], skills=["a"])
    r = _row(paired_comparison([load_run(ra), load_run(rb)]), 0, "a")
    assert (r["a"], r["b"], r["n"], r["a_only"], r["b_only"]) == ("imanip", "tib", 3, 1, 0)
    assert r["rate_a"] == pytest.approx(2 / 3) and r["diff"] == pytest.approx(1 / 3)


def test_old_and_new_rows_pool_the_episodes_of_their_skills(tmp_path):
    def stages(flags):
        return [_stage(["a", "b"], ["a", "b"], {"a": flags, "b": flags}),
                _stage(["c"], ["a", "b", "c"], {"a": flags, "b": flags, "c": flags})]

    ra = _run(tmp_path / "a", "imanip", 0, stages(A10))
    rb = _run(tmp_path / "b", "tib", 0, stages(B10))
    early = _run(tmp_path / "early", "early", 0, stages(B10)[:1])
    result = paired_comparison([load_run(ra), load_run(rb), load_run(early)])
    assert result["missing"] == [dict(path=str(early / "results.json"), stage=1, skill=None,
                                      reason=f"no stage 1 to pair with {ra / 'results.json'}'s (a run that "
                                             "stopped early?)"),
                                 dict(path=str(early / "results.json"), stage=1, skill=None,
                                      reason=f"no stage 1 to pair with {rb / 'results.json'}'s (a run that "
                                             "stopped early?)")]
    assert _row(result, 0, "a", a="tib")["b"] == "early"
    assert f"- not paired: {early / 'results.json'} stage 1: no stage 1" in paired_table(result)
    result = paired_comparison([load_run(ra), load_run(rb)])
    old = _row(result, 1, "old")
    assert old["pooled"] and old["skills"] == ["a", "b"]
    assert (old["n"], old["a_only"], old["b_only"]) == (20, 8, 2) and old["diff"] == pytest.approx(0.3)
    new = _row(result, 1, "new")
    assert new["skills"] == ["c"] and new["n"] == 10
    assert _row(result, 0, "new")["skills"] == ["a", "b"]
    assert not [r for r in result["rows"] if r["stage"] == 0 and r["skill"] == "old"]
    assert [r["skill"] for r in result["rows"] if r["stage"] == 1] == ["a", "b", "c", "old", "new"]


def test_a_run_without_outcomes_is_named_in_missing(tmp_path):
    ra = _run(tmp_path / "a", "imanip", 0, [_stage(["a"], ["a"], {"a": A10})], skills=["a"])
    bare = _stage(["a"], ["a"], {"a": B10})
    del bare["outcomes"]
    rb = _run(tmp_path / "b", "tib", 0, [bare], skills=["a"])
    result = paired_comparison([load_run(ra), load_run(rb)])
    assert result["rows"] == []
    assert result["missing"] == [dict(path=str(rb / "results.json"), stage=0, skill="a",
                                      reason="no per-episode outcomes")]
    assert f"not paired: {rb / 'results.json'} stage 0 a: no per-episode outcomes" in paired_table(result)


def test_runs_pair_on_their_seed_and_a_repeated_run_is_refused(tmp_path):
    one = [_stage(["a"], ["a"], {"a": A10})]
    other = [_stage(["a"], ["a"], {"a": B10})]
    docs = [load_run(_run(tmp_path / "a0", "imanip", 0, one, skills=["a"])),
            load_run(_run(tmp_path / "a1", "imanip", 1, other, skills=["a"])),
            load_run(_run(tmp_path / "b1", "tib", 1, one, skills=["a"])),
            load_run(_run(tmp_path / "b0", "tib", 0, other, skills=["a"])),
            load_run(_run(tmp_path / "b2", "tib", 2, other, skills=["a"]))]
    result = paired_comparison(docs)
    r = _row(result, 0, "a")
    # seed 0: A10 vs B10 (4 / 1), seed 1: B10 vs A10 (1 / 4); seed 2 has no imanip run
    assert r["seeds"] == [0, 1] and (r["n"], r["a_only"], r["b_only"]) == (20, 5, 5)
    assert result["missing"] == [dict(path=str(tmp_path / "b2" / "results.json"), stage=None, skill=None,
                                      reason="no 'imanip' run with seed 2 to pair with")]
    again = load_run(_run(tmp_path / "again", "tib", 1, one, skills=["a"]))
    with pytest.raises(ValueError, match="both method 'tib' seed 1 on 'B2-1N1'") as err:
        paired_comparison(docs + [again])
    assert str(tmp_path / "b1") in str(err.value) and str(tmp_path / "again") in str(err.value)


def test_every_two_methods_pair_within_their_scenario_only(tmp_path):
    st = [_stage(["a"], ["a"], {"a": A10})]
    docs = [load_run(_run(tmp_path / m, m, 0, st, skills=["a"])) for m in ("x", "y", "z")]
    docs.append(load_run(_run(tmp_path / "w", "w", 0, st, scenario="B1-1N1", skills=["a"])))
    pairs = [(r["a"], r["b"]) for r in paired_comparison(docs)["rows"] if not r["pooled"]]
    assert pairs == [("x", "y"), ("x", "z"), ("y", "z")]


def test_a_seed_asking_for_another_variation_is_not_the_same_episode(tmp_path):
    a = _outcomes([T, T, T], seeds=[0, 1, 2], variation=[0, 1, 0])
    b = _outcomes([F, F, F], seeds=[0, 1, 2], variation=[0, 0, 0])
    ra = _run(tmp_path / "a", "imanip", 0, [_stage(["a"], ["a"], {"a": a})], skills=["a"])
    rb = _run(tmp_path / "b", "tib", 0, [_stage(["a"], ["a"], {"a": b})], skills=["a"])
    result = paired_comparison([load_run(ra), load_run(rb)])
    assert _row(result, 0, "a")["n"] == 2
    assert "seeds [1] ask for other variations" in result["missing"][0]["reason"]


def test_malformed_outcomes_and_other_stages_name_the_file(tmp_path):
    broken = _outcomes(A10)
    broken["success"] = broken["success"][:-1]
    ra = _run(tmp_path / "a", "imanip", 0, [_stage(["a"], ["a"], {"a": A10})], skills=["a"])
    rb = _run(tmp_path / "b", "tib", 0, [_stage(["a"], ["a"], {"a": broken})], skills=["a"])
    with pytest.raises(DataFileError, match=r"stage 0 outcomes\['a'\]\['success'\] must be a list with one entry "
                                            r"per seed \(10\), got 9 entries"):
        paired_comparison([load_run(ra), load_run(rb)])
    rc = _run(tmp_path / "c", "tib", 0, [_stage(["b"], ["b"], {"a": A10, "b": A10})], skills=["a", "b"])
    with pytest.raises(DataFileError, match="stage 0 'new' is \\['b'\\]"):
        paired_comparison([load_run(ra), load_run(rc)])


# -- the command line -----------------------------------------------------------------------

def test_report_paired_prints_the_table_after_the_comparison(tmp_path, capsys):
    from imanip.cli import main

    def stages(first, second):
        return [_stage(["a"], ["a"], {"a": first}), _stage(["b"], ["a", "b"], {"a": second, "b": first})]

    ra = _run(tmp_path / "a", "imanip", 0, stages(A10, [T] * 10), skills=["a", "b"])
    rb = _run(tmp_path / "b", "tib", 0, stages(B10, [T] * 10), skills=["a", "b"])
    assert main(["report", str(ra), str(rb), "--paired"]) == 0
    out = capsys.readouterr().out
    assert out.index("| B2-1N1 | imanip | 1 |") < out.index("| scenario | stage | skill | A | B | n |")
    assert "| B2-1N1 | 0 | a | imanip | tib | 10 | 70.0 | 40.0 | +30.0 | -11.8 to +71.8 | 4/1 | 0.375 |" in out
    assert "| B2-1N1 | 1 | **Old** | imanip | tib | 10 | 100.0 | 100.0 | +0.0 | -27.8 to +27.8* | 0/0 | 1.000 |" in out
    assert "| B2-1N1 | 1 | **New** | imanip | tib | 10 | 70.0 | 40.0 | +30.0 |" in out
    assert "Newcombe's method 10" in out

    assert main(["report", str(ra), str(rb), "--paired", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {r["method"] for r in doc["rows"]} == {"imanip", "tib"}
    assert _row(doc["paired"], 0, "a")["mcnemar_p"] == pytest.approx(0.375) and doc["paired"]["missing"] == []

    assert main(["report", str(ra), str(rb)]) == 0
    assert "McNemar" not in capsys.readouterr().out
    assert main(["report", str(ra), str(rb), "--json"]) == 0
    assert "paired" not in json.loads(capsys.readouterr().out)


def test_report_paired_names_a_run_given_twice_under_another_folder(tmp_path, capsys):
    from imanip.cli import main

    st = [_stage(["a"], ["a"], {"a": A10})]
    ra = _run(tmp_path / "a", "imanip", 0, st, skills=["a"])
    copy = _run(tmp_path / "copy", "imanip", 0, st, skills=["a"])
    assert main(["report", str(ra), str(copy), "--paired"]) == 1
    err = capsys.readouterr().err
    assert "imanip report:" in err and "both method 'imanip' seed 0" in err and "pairing needs one run" in err
