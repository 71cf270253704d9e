"""The study table, its claims on paired episodes, the figure and ``imanip study``."""

import json

import numpy as np
import pytest

from imanip.cli import main
from imanip.files import DataFileError
from imanip.report.against import against_reference, against_table
from imanip.report.claims import (Episodes, claims_table, learned, new_skill_against, paired_metric, study_claims,
                                  verdict)
from imanip.report.compare import load_run
from imanip.report.study import base_forgetting, is_complete, method_groups, study_summary, study_table

SEEDS = list(range(100000, 100020))
SKILLS = ["a", "b", "c", "d"]  # B2-2N1: a, b the base; c, then d


def _flags(rate, rng):
    k = int(round(rate * len(SEEDS)))
    flags = np.zeros(len(SEEDS), bool)
    flags[rng.choice(len(SEEDS), k, replace=False)] = True
    return [bool(x) for x in flags]


def _doc(tmp_path, method, seed, rates, stages=3, name=None, one_step=False):
    """A B2-2N1 run whose stage t has each learned skill at ``rates[t][skill]`` over the seeds."""
    rng = np.random.default_rng(hash((method, seed)) % 2**32)
    plan = [(["a", "b"], ["a", "b"]), (["c"], ["a", "b", "c"]), (["d"], SKILLS)][:stages]
    out = []
    for t, (new, learned_) in enumerate(plan):
        outcomes = {s: dict(seed=SEEDS, success=_flags(rates[t][s], rng)) for s in learned_}
        success = {s: sum(o["success"]) / len(SEEDS) for s, o in outcomes.items()}
        out.append(dict(new=new, learned=learned_, success=success, outcomes=outcomes, trainable_params=10,
                        seconds=360.0))
    folder = tmp_path / (name or f"{method}_seed{seed}")
    folder.mkdir(parents=True)
    scenario, skills = ("B2-1N1", SKILLS[:3]) if one_step else ("B2-2N1", SKILLS)
    (folder / "results.json").write_text(json.dumps(dict(scenario=scenario, method=method, seed=seed, skills=skills,
                                                         stages=out, hardware=dict(cores=2))))
    return load_run(folder)


BASE = {"a": 0.5, "b": 0.5}
KEEPS = [BASE, dict(BASE, c=0.4), dict(BASE, c=0.4, d=0.3)]
FORGETS = [BASE, dict(a=0.1, b=0.0, c=0.5), dict(a=0.0, b=0.05, c=0.0, d=0.4)]


@pytest.fixture
def runs(tmp_path):
    return [_doc(tmp_path, "keep", 0, KEEPS), _doc(tmp_path, "keep", 1, KEEPS),
            _doc(tmp_path, "forget", 0, FORGETS), _doc(tmp_path, "forget", 1, FORGETS)]


def test_a_paired_metric_is_the_runs_own_metric_difference(runs):
    groups = method_groups(runs)
    test = paired_metric(groups["keep"], groups["forget"], "all_average")
    want = np.mean([k["metrics"]["avg_all"] - f["metrics"]["avg_all"] for k, f in zip(groups["keep"], groups["forget"])])
    assert test["diff"] == pytest.approx(want) and test["seeds"] == [0, 1]
    assert test["ci"][0] < test["diff"] < test["ci"][1]
    # every learned skill after the base, both seeds: (3 + 4) cells of 20 episodes, twice
    assert test["episodes"] == 2 * 7 * 20
    assert verdict(test, +1) == "confirmed" and verdict(test, -1) == "refuted"
    forgetting = paired_metric(groups["keep"], groups["forget"], "base_forgetting")
    assert forgetting["diff"] == pytest.approx(np.mean([base_forgetting(k) - base_forgetting(f)
                                                        for k, f in zip(groups["keep"], groups["forget"])]))
    assert verdict(forgetting, -1) == "confirmed"


def test_the_same_episodes_decide_nothing(tmp_path):
    a, b = _doc(tmp_path, "x", 0, KEEPS), _doc(tmp_path, "y", 0, KEEPS, name="same")
    b_eps = Episodes.of(b)
    # rebuild y from x's episodes: the same outcomes under another method name
    assert Episodes.of(a).success.shape == b_eps.success.shape == (3, 4, 20)
    test = paired_metric([a], [dict(a, method="y")], "all_average")
    assert test["diff"] == 0 and test["mcnemar_p"] == 1.0 and test["ci"] == [0.0, 0.0]
    assert verdict(test) == "undecided"


def test_the_bootstrap_repeats_itself(runs):
    groups = method_groups(runs)
    first = paired_metric(groups["keep"], groups["forget"], "all_average")
    assert paired_metric(groups["keep"], groups["forget"], "all_average") == first


def test_an_unfinished_run_is_left_out_of_the_claims_and_the_averages(tmp_path, runs):
    partial = _doc(tmp_path, "forget", 2, FORGETS, stages=2)
    keep2 = _doc(tmp_path, "keep", 2, KEEPS)
    assert not is_complete(partial) and is_complete(keep2)
    groups = method_groups(runs + [partial, keep2])
    assert paired_metric(groups["keep"], groups["forget"], "all_average")["seeds"] == [0, 1]
    row = next(r for r in study_summary(runs + [partial]) if r["method"] == "forget")
    assert row["complete_seeds"] == [0, 1] and row["seeds"] == [0, 1, 2]
    assert row["avg_all"]["n"] == 2 and row["all"][0]["n"] == 3  # step 1 counts the partial run
    assert "0,1,2 (complete: 0,1)" in study_table(study_summary(runs + [partial]))


def test_a_run_without_its_episodes_cannot_back_a_claim(runs):
    doc = dict(runs[0])
    doc["stages"] = [dict(st) for st in doc["stages"]]
    doc["stages"][1] = dict(doc["stages"][1], outcomes={})
    with pytest.raises(DataFileError, match="stage 1 'a' has no per-episode outcomes"):
        Episodes.of(doc)


def test_the_table_gives_the_mean_and_the_seeds_range(tmp_path):
    one = _doc(tmp_path, "m", 0, KEEPS)
    other = _doc(tmp_path, "m", 1, [BASE, dict(BASE, c=0.2), dict(BASE, c=0.2, d=0.1)])
    row = study_summary([one, other])[0]
    assert row["new"][0]["lo"] == pytest.approx(0.2) and row["new"][0]["hi"] == pytest.approx(0.4)
    assert row["cpu_hours"]["mean"] == pytest.approx(3 * 360 * 2 / 3600)
    text = study_table([row], labels={"m": "ours"})
    assert "| ours | 0,1 |" in text and "25.0 % [15.0, 35.0]" in text  # New-avg: (0.4 + 0.3) / 2 and (0.2 + 0.1) / 2


def test_a_new_skill_is_learned_against_the_base_on_the_same_seeds(tmp_path):
    run = _doc(tmp_path, "m", 0, [BASE, dict(BASE, c=0.9), dict(BASE, c=0.9, d=0.0)])
    zero = {s: dict(per_episode=[False] * len(SEEDS), per_episode_seed=SEEDS) for s in ("c", "d")}
    rows = new_skill_against([run], zero)
    assert [(r["step"], r["skill"], learned(r)) for r in rows] == [(1, ["c"], "learned"), (2, ["d"], "not learned")]
    with pytest.raises(DataFileError, match="'d' with per-episode seeds"):
        new_skill_against([run], {"c": zero["c"]})


def test_the_claims_name_the_methods_they_lack(runs):
    groups = method_groups(runs)
    rows = study_claims(dict(imanip=groups["keep"], finetune=groups["forget"], adapters=groups["keep"]),
                        ours="adapters", labels={"adapters": "ours"})
    by = {r["claim"]: r for r in rows}
    assert by["iManip forgets the base skills less than finetune"]["verdict"] == "confirmed"
    assert "iManip's All-average is above TIB's" not in by  # no TIB run: no row, not a made-up one
    forgets = by["target: ours forgets <= 3 pts of the base skills after the last step"]
    assert forgets["verdict"] == "met" or forgets["verdict"].startswith("missed by ")
    assert "target: ours's All-average >= joint training's" not in by  # no joint run
    assert "| **confirmed** |" in claims_table(rows)


def test_imanip_study_prints_the_table_and_claims_and_draws_the_figure(runs, tmp_path, capsys):
    folders = [str(tmp_path / f"{m}_seed{s}") for m in ("keep", "forget") for s in (0, 1)]
    zero = tmp_path / "zero.json"
    zero.write_text(json.dumps({s: dict(per_episode=[False] * 20, per_episode_seed=SEEDS, success=0.0)
                                for s in ("c", "d")}))
    png = tmp_path / "fig" / "study.png"
    assert main(["study", *folders, "--ours", "keep", "--label", "keep=ours", "--zero-shot", str(zero),
                 "--figure", str(png)]) == 0
    out = capsys.readouterr().out
    assert "| ours | 0,1 |" in out and "ours learns the new skill at each step" in out
    assert png.stat().st_size > 10_000
    assert main(["study", *folders, "--label", "keep"]) == 1
    assert "--label 'keep': expected METHOD=NAME" in capsys.readouterr().err
    assert main(["study", *folders, "--ours", "tib"]) == 1
    assert "--ours 'tib': no run of that method" in capsys.readouterr().err
    assert main(["study", *folders, "--zero-shot", folders[0] + "/results.json"]) == 1
    assert "no skill with per-episode outcomes" in capsys.readouterr().err


def _one_step(tmp_path):
    """Three rows of one method under three settings, each in its own folder, two seeds."""
    rows = dict(plain=[BASE, dict(a=0.0, b=0.1, c=0.5)], replay=[BASE, dict(a=0.4, b=0.5, c=0.5)],
                other=[BASE, dict(a=0.1, b=0.1, c=0.1)])
    return {name: [_doc(tmp_path / name, "imanip", s, rates, stages=2, one_step=True) for s in (0, 1)]
            for name, rates in rows.items()}


def test_every_row_is_read_against_the_reference_old_and_new_apart(tmp_path):
    groups = _one_step(tmp_path)
    rows = {r["row"]: r for r in against_reference(groups, "plain")}
    assert "old_test" not in rows["plain"] and rows["plain"]["old"]["mean"] == pytest.approx(0.05)
    old, new = rows["replay"]["old_test"], rows["replay"]["new_test"]
    assert old["n"] == 2 * 2 * 20 and new["n"] == 2 * 20  # two old skills, one new, both seeds
    assert old["diff"] == pytest.approx(0.4) and old["ci"][0] > 0 and old["mcnemar_p"] < 1e-6
    assert new["diff"] == pytest.approx(0.0)
    assert rows["other"]["new_test"]["diff"] == pytest.approx(-0.4)
    text = against_table(list(rows.values()), {"plain": "R1"})
    assert "Old − R1" in text and "| replay | 0,1 |" in text and "(reference)" in text
    with pytest.raises(ValueError, match="--against 'temporal': no such row"):
        against_reference(groups, "temporal")


def test_imanip_study_makes_rows_of_folders_and_draws_a_one_step_study(tmp_path, capsys):
    groups = _one_step(tmp_path)
    folders = [str(tmp_path / name / f"imanip_seed{s}") for name in groups for s in (0, 1)]
    # one method in every folder: as methods they are one row, and the same seed twice is refused
    assert main(["study", *folders]) == 1
    assert "both 'imanip' seed 0" in capsys.readouterr().err
    png = tmp_path / "rows.png"
    assert main(["study", *folders, "--by", "folder", "--against", "plain", "--figure", str(png)]) == 0
    out = capsys.readouterr().out
    assert "| replay | 0,1 |" in out and "Old − plain" in out
    assert png.stat().st_size > 10_000


def test_our_targets_say_met_or_by_how_much_they_are_missed(runs):
    groups = method_groups(runs)
    ceilings = {s: dict(per_episode=[True] * 10 + [False] * 10, per_episode_seed=SEEDS) for s in ("c", "d")}
    rows = study_claims(dict(ours=groups["keep"], joint=groups["forget"]), ceilings=ceilings, ours="ours")
    by = {r["claim"]: r for r in rows}
    # keep: All-average above forget's, so the joint target is met
    assert by["target: ours's All-average >= joint training's"]["verdict"] == "met"
    # New of keep: c 40 %, d 30 % against ceilings of 50 %: missed by 15 points
    assert by["target: ours's New-average >= the mean of the single-skill ceilings"]["verdict"] == "missed by 15.0 pts"
