"""A published continual result re-created through the user's path and the script.

The first probe point of the B5-1N1 adapters run (docs/results/continual/B5-1N1/
adapters_lr3e-3_seed0.json, made by benchmarks/continual.py before it became a client of
``imanip run``): the grown base's keyframe match on 5 held-out demos of each of the six
skills, before the stage trains. Both doors record those demos afresh and must find the
published numbers (exactly on the CPU kind they were measured on; another kind rounds its
float32 convolutions otherwise, so there by at most one keyframe observation per skill).
"""

import json

import pytest
from benchmark_scripts import BENCHMARKS, load_benchmark

from imanip.cli import main as imanip_main
from imanip.hardware import hardware

ROOT = BENCHMARKS.parent
PUBLISHED = json.loads((ROOT / "docs/results/continual/B5-1N1/adapters_lr3e-3_seed0.json").read_text())
SETTINGS = ["--demos", "1", "--steps", "1", "--warmup-steps", "0", "--episodes", "1", "--probe-at", "0", "--probe-heldout-demos", "5",
            "--logger", "none"]


def _agrees(evals):
    first = next(e for e in evals if e["stage"] == 1 and e["step"] == 0)
    want = PUBLISHED["evals"][0]["heldout_keyframes"]
    got = first["heldout_keyframes"]
    assert set(got) == set(want)
    same_cpu = all(hardware()[k] == PUBLISHED["hardware"][k] for k in ("cpu", "avx512", "amx_bf16", "torch"))
    for skill, rec in want.items():
        assert got[skill]["samples"] == rec["samples"], skill
        tolerance = 0 if same_cpu else 1 / rec["samples"] + 1e-4
        for head in ("trans", "rot", "grip", "collision", "all"):
            assert abs(got[skill][head] - rec[head]) <= tolerance, (skill, head, got[skill][head], rec[head])


@pytest.mark.slow
def test_the_first_probe_point_of_a_published_run_both_ways(simulator, tmp_path, capsys):
    data, cache = str(tmp_path / "data"), str(tmp_path / "cache")
    common = ["--data-dir", data, "--eval-cache", cache] + SETTINGS
    base = str(ROOT / "docs/results/policies/base5.pt")
    assert load_benchmark("continual").main(["--base", base, "--new", "slide_block", "--method", "adapters",
                                             "--run-dir", str(tmp_path / "script")] + common) == 0
    _agrees(json.loads(capsys.readouterr().out.splitlines()[-1])["evals"])
    assert imanip_main(["run", str(ROOT / "recipes/new_skill.py"), "--base-policy", base, "--new", "slide_block",
                        "--methods", "adapters", "--out", str(tmp_path / "user")] + common) == 0
    _agrees(json.loads((tmp_path / "user" / "adapters_seed0" / "results.json").read_text())["probe"]["evals"])
