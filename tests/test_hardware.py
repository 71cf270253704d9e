import sys

from imanip import experiment
from imanip.hardware import hardware


def test_hardware_reads_the_model_and_the_extensions_that_change_kernels(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t\t: fpu sse2 avx2 avx512f amx_bf16\n"
                    "processor\t: 1\nmodel name\t: Test CPU 9000\nflags\t\t: fpu\n")
    got = hardware(info)
    assert got["cpu"] == "Test CPU 9000" and got["avx512"] and got["amx_bf16"]
    info.write_text("model name\t: Other\nflags\t\t: fpu sse2 avx2\n")
    got = hardware(info)
    assert got["cpu"] == "Other" and not got["avx512"] and not got["amx_bf16"]
    assert got["cores"] >= 1 and got["threads"] >= 1 and got["torch"]
    # no cpuinfo (not Linux): still a record, the extensions reported absent
    assert hardware(tmp_path / "missing")["avx512"] is False


def test_the_command_is_written_as_typed(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/x/site-packages/imanip/cli.py", "run", "recipes/quickstart.py",
                                      "--set", "data_dir=my runs/data"])
    assert experiment.process_command() == "imanip run recipes/quickstart.py --set 'data_dir=my runs/data'"
    monkeypatch.setattr(sys, "argv", ["/venv/bin/imanip", "run", "r.py"])
    assert experiment.process_command() == "imanip run r.py"
