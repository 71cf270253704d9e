"""benchmarks/policy_forward.py prints both sides' timings and that their outputs agree."""

import json
from benchmark_scripts import load_benchmark


def test_prints_both_kernels_timings_and_agreeing_outputs(capsys):
    bench = load_benchmark("policy_forward")
    assert bench.main(["--repeats", "1", "--windows", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["forward_ms"]) == {"onednn", "native"}
    assert all(v["median"] > 0 for v in out["forward_ms"].values()) and out["speedup"] > 0
    assert out["max_abs_output_diff"] < 1e-3
    # the benchmark puts the library's rule back
    import imanip.models.conv as conv

    assert conv._onednn_ready.__name__ == "_onednn_ready"
