"""Files are data: planted pickles never run, damaged files are named, folders are not clobbered."""

import json
import os
import pickle

import numpy as np
import pytest
import torch

from imanip.files import (DataFileError, FolderLocked, atomic_torch_save, claim_output, folder_lock, load_tensors,
                          read_json, save_described, sidecar)


class Payload:
    """Unpickling this creates a marker file: the proof that a load ran code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def plant(path, marker):
    with open(path, "wb") as f:
        pickle.dump({"policy": Payload(marker)}, f)
    return path


def test_a_planted_pickle_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"x": Payload(marker)}, tmp_path / "torch_style.pt")
    plant(tmp_path / "plain.pkl", marker)
    for name in ("torch_style.pt", "plain.pkl"):
        with pytest.raises(DataFileError, match="pickled Python objects") as info:
            load_tensors(tmp_path / name)
        assert name in str(info.value)
        assert not marker.exists(), f"loading {name} ran its payload"


def test_damaged_checkpoints_get_one_clear_error(tmp_path):
    good = atomic_torch_save({"w": torch.ones(1000)}, tmp_path / "good.pt")
    data = good.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "empty.pt").write_bytes(b"")
    (tmp_path / "noise.pt").write_bytes(os.urandom(4096))
    for name, pattern in (("cut.pt", "truncated"), ("empty.pt", "empty"), ("noise.pt", "truncated|pickled")):
        with pytest.raises(DataFileError, match=pattern) as info:
            load_tensors(tmp_path / name)
        assert name in str(info.value)
    with pytest.raises(FileNotFoundError, match="no such"):
        load_tensors(tmp_path / "missing.pt")
    assert torch.equal(load_tensors(good)["w"], torch.ones(1000))


def test_a_checksum_catches_bytes_changed_after_writing(tmp_path):
    path = save_described({"w": torch.arange(4096.0)}, tmp_path / "policy.pt", {"kind": "test"})
    assert json.loads(sidecar(path).read_text())["kind"] == "test"
    raw = bytearray(path.read_bytes())
    raw[-200:-176] = os.urandom(24)  # inside the tensor data: torch alone would load it
    path.write_bytes(bytes(raw))
    with pytest.raises(DataFileError, match="corrupted"):
        load_tensors(path)


def test_a_crash_between_the_two_renames_still_verifies(tmp_path):
    path = save_described({"step": 1}, tmp_path / "trainer.pt", {})
    old = path.read_bytes()
    save_described({"step": 2}, path, {})
    path.write_bytes(old)  # as if the process died after the sidecar, before the rename
    assert load_tensors(path)["step"] == 1


def test_only_plain_data_is_written(tmp_path):
    with pytest.raises(TypeError, match="ndarray"):
        atomic_torch_save({"rng": np.zeros(3)}, tmp_path / "x.pt")
    assert not list(tmp_path.iterdir()), "a refused save left a file behind"


def test_read_json_names_file_and_key(tmp_path):
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(DataFileError, match="a.json: not valid JSON"):
        read_json(tmp_path / "a.json")
    (tmp_path / "b.json").write_text("{}")
    with pytest.raises(DataFileError, match=r"missing key\(s\) \['bounds'\]"):
        read_json(tmp_path / "b.json", required=("bounds",))


def test_claim_output_never_touches_what_it_did_not_write(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="notes.txt"):
        claim_output(out, ["policy.pt"], overwrite=True)
    assert (out / "notes.txt").read_text() == "mine"
    (out / "notes.txt").unlink()
    (out / "policy.pt").write_text("old")
    with pytest.raises(FileExistsError, match="pass --resume to continue it, --overwrite to replace it"):
        claim_output(out, ["policy.pt"])
    with pytest.raises(FileExistsError, match="pass --overwrite to replace it, or") as info:
        claim_output(out, ["policy.pt"], resume_flag=None)  # a command that cannot continue
    assert "--resume" not in str(info.value)
    claim_output(out, ["policy.pt"], resumable=True)
    assert (out / "policy.pt").exists()
    claim_output(out, ["policy.pt"], overwrite=True)
    assert not (out / "policy.pt").exists()


def test_a_second_process_is_kept_out_of_a_locked_folder(tmp_path):
    with folder_lock(tmp_path / "run"):
        with pytest.raises(FolderLocked, match=f"pid {os.getpid()}"):
            with folder_lock(tmp_path / "run"):
                pass
    with folder_lock(tmp_path / "run"):  # released on exit
        pass


def test_any_random_bytes_give_the_one_error(tmp_path):
    import random

    rng = random.Random(0)
    for i in range(200):
        path = tmp_path / f"noise{i}.pt"
        path.write_bytes(bytes(rng.getrandbits(8) for _ in range(rng.choice([1, 7, 64, 512, 4096]))))
        with pytest.raises(DataFileError):
            load_tensors(path)


def test_bytes_changed_inside_are_caught_without_a_sidecar(tmp_path):
    path = atomic_torch_save({"w": torch.arange(4096.0)}, tmp_path / "weights.pt")
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 24] = bytes(24)  # inside the tensor data: torch alone would load it
    path.write_bytes(bytes(raw))
    assert not sidecar(path).exists() and torch.load(path, weights_only=True)["w"].shape == (4096,)
    with pytest.raises(DataFileError, match=r"weights.pt: corrupted checkpoint: entry .* fails its CRC-32"):
        load_tensors(path)


def test_a_json_file_where_a_torch_file_belongs_is_named(tmp_path):
    path = save_described({"w": torch.ones(3)}, tmp_path / "policy.pt", {"kind": "test"})
    with pytest.raises(DataFileError, match=f"a JSON file, the description of {path}, not a checkpoint; "
                                            f"pass {path}"):
        load_tensors(sidecar(path))
    (tmp_path / "other.json").write_text('{"a": 1}')
    with pytest.raises(DataFileError, match="other.json: a JSON file, not a checkpoint"):
        load_tensors(tmp_path / "other.json")
