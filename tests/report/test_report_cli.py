import json
import subprocess
import sys

import pytest

from test_metrics import STAGES


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "imanip.cli", *args], capture_output=True, text=True)


def _write(folder, method, seed, stages=STAGES):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(
        json.dumps({"scenario": "B2-2N1", "method": method, "seed": seed, "skills": ["a", "b", "c", "d"], "stages": stages})
    )
    return folder


@pytest.mark.slow
def test_report_recomputes_metrics_of_a_hand_written_run(tmp_path):
    run = _write(tmp_path / "r", "imanip", 0)
    out = _cli("report", str(run), "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert abs(doc["metrics"]["avg_all"] - (2 / 3 + 0.5) / 2) < 1e-9
    md = _cli("report", str(run), "--write").stdout
    assert "| **Old** | - | 50.0 | 36.7 |" in md and "| a | 80.0 | 40.0 | 20.0 | 60.0 |" in md
    assert (run / "report.md").is_file() and (run / "plots" / "success_matrix.png").is_file()


@pytest.mark.slow
def test_report_compares_methods_across_seeds(tmp_path):
    better = [dict(s, success={k: min(1.0, v + 0.1) for k, v in s["success"].items()}) for s in STAGES]
    runs = [_write(tmp_path / "a0", "tib", 0), _write(tmp_path / "a1", "tib", 1, better),
            _write(tmp_path / "b0", "imanip", 0, better)]
    out = _cli("report", *map(str, runs), "--json")
    rows = {r["method"]: r for r in json.loads(out.stdout)["rows"]}
    assert rows["tib"]["seeds"] == [0, 1] and rows["tib"]["avg_all_std"] > 0
    assert rows["imanip"]["avg_all"] > rows["tib"]["avg_all"]
    table = _cli("report", *map(str, runs)).stdout
    assert "| B2-2N1 | tib | 2 |" in table


@pytest.mark.slow
def test_report_names_what_is_wrong(tmp_path):
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text(json.dumps({"scenario": "B1-1N1", "stages": []}))
    out = _cli("report", str(tmp_path / "bad"))
    assert out.returncode == 1 and "missing key(s) ['skills']" in out.stderr
    out = _cli("report", str(tmp_path / "nothing"))
    assert out.returncode == 1 and "no results.json" in out.stderr


@pytest.mark.slow
def test_report_says_what_it_writes_and_refuses_one_run_twice(tmp_path):
    run = _write(tmp_path / "r", "imanip", 0)
    out = _cli("report", str(run))
    assert out.returncode == 0 and not (run / "report.md").exists(), "report wrote without --write"
    out = _cli("report", str(run), "--write")
    assert out.returncode == 0 and "wrote" in out.stderr and (run / "report.md").is_file()
    out = _cli("report", str(run), str(run / "results.json"))
    assert out.returncode == 1 and "same run" in out.stderr
