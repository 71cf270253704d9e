"""benchmarks/study_stages.py on a committed study run: the closed loop beside the probe."""

from benchmark_scripts import BENCHMARKS, load_benchmark

RUN = BENCHMARKS.parent / "docs" / "results" / "study" / "main" / "adapters_seed0"


def test_the_stages_of_a_published_run():
    rows = load_benchmark("study_stages").stage_rows(RUN)
    assert rows[0]["all"] == 0.4 and "keyframes" not in rows[0]
    assert rows[1]["new"] == ["slide_block"] and rows[1]["new_success"] == 0.08 and rows[1]["old"] == 0.4
    # the adapters keep every old skill's outputs: no held-out match moved at any stage
    assert all(r["old_moved"] == 0.0 for r in rows[1:])
    assert rows[1]["keyframes"] == (0.9833, 0.2667) and rows[1]["params"] == 43412


def test_a_published_run_as_a_row_of_the_main_table():
    bench = load_benchmark("study_stages")
    row = bench.method_row(RUN)
    assert row["method"] == "adapters" and row["steps"] == 5 and row["forgetting"] == 0.0
    assert row["params"] == 43412 and row["cpu_hours"] > 0
    assert "| adapters | 0 | 34.7 % |" in bench.methods_table([RUN])


def test_where_a_published_run_spent_its_time():
    bench = load_benchmark("study_stages")
    row = bench.cost_row(RUN)
    # training is the probe's clock at each stage's end; the rest is the stages' other work
    assert row["stages"] == 5 and 0 < row["training"] < row["wall"]
    assert row["training"] + row["rest"] == row["wall"]
    assert row["cpu_hours"] == (row["wall"] + row["base"]) * 2 / 3600
    assert "| adapters seed 0 | 5 |" in bench.costs_table([RUN]) and "| total | 5 |" in bench.costs_table([RUN])
