"""Datasets and memories on disk: plain arrays only, checked against their metadata."""

import json
import pickle

import numpy as np
import pytest
import torch

from imanip.data.dataset import KeyframeDataset
from imanip.data.memory import ReplayMemory
from imanip.files import DataFileError
from synthetic_data import synthetic_dataset


def test_round_trip_keeps_every_column_exactly(tmp_path):
    ds = synthetic_dataset(n=12)
    again = KeyframeDataset.load(ds.save(tmp_path / "ds"))
    for key in ds.data.keys(include_nested=True, leaves_only=True):
        assert torch.equal(ds.data.get(key), again.data.get(key)), key
        assert ds.data.get(key).dtype == again.data.get(key).dtype
    again.data["obs", "rgb"][0] = 0  # copy-on-write: the file never changes
    assert torch.equal(KeyframeDataset.load(tmp_path / "ds").data["obs", "rgb"], ds.data["obs", "rgb"])


def test_a_cut_column_is_refused_before_anything_trains_on_it(tmp_path):
    path = synthetic_dataset(n=12).save(tmp_path / "ds")
    rgb = path / "columns" / "obs.rgb.npy"
    size = rgb.stat().st_size
    with open(rgb, "r+b") as f:
        f.truncate(size // 2)
    with pytest.raises(DataFileError, match="obs.rgb.npy: truncated"):
        KeyframeDataset.load(path)
    assert rgb.stat().st_size == size // 2, "loading grew the file back"


def test_metadata_that_disagrees_with_the_columns_is_named(tmp_path):
    path = synthetic_dataset(n=12).save(tmp_path / "ds")
    meta = json.loads((path / "meta.json").read_text())
    (path / "meta.json").write_text(json.dumps(dict(meta, samples=13)))
    with pytest.raises(DataFileError, match="holds 12 rows, the metadata says 13"):
        KeyframeDataset.load(path)
    (path / "meta.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "bounds"}))
    with pytest.raises(DataFileError, match="bounds"):
        KeyframeDataset.load(path)
    (path / "meta.json").write_text(json.dumps(dict(meta, instructions=[])))
    with pytest.raises(DataFileError, match="instructions"):
        KeyframeDataset.load(path)


def test_a_pickled_array_or_the_old_buffer_layout_is_refused(tmp_path):
    path = synthetic_dataset(n=4).save(tmp_path / "ds")
    np.save(path / "columns" / "episode.npy", np.array([object()] * 4, dtype=object), allow_pickle=True)
    with pytest.raises(DataFileError, match="episode.npy"):
        KeyframeDataset.load(path)
    old = tmp_path / "old"
    (old / "buffer").mkdir(parents=True)
    (old / "buffer" / "prefetch.pkl").write_bytes(pickle.dumps(1))
    (old / "meta.json").write_text(json.dumps(dict(skill="x", instructions=["a"], samples=1, bounds=[0] * 6)))
    with pytest.raises(DataFileError, match="re-record"):
        KeyframeDataset.load(old)


def test_saving_never_clobbers(tmp_path):
    ds = synthetic_dataset(n=4)
    (tmp_path / "mixed").mkdir()
    (tmp_path / "mixed" / "thesis.tex").write_text("keep me")
    with pytest.raises(FileExistsError, match="thesis.tex"):
        ds.save(tmp_path / "mixed", overwrite=True)
    assert (tmp_path / "mixed" / "thesis.tex").read_text() == "keep me"
    ds.save(tmp_path / "ds")
    with pytest.raises(FileExistsError, match="--overwrite"):
        ds.save(tmp_path / "ds")
    bigger = synthetic_dataset(n=6)
    bigger.save(tmp_path / "ds", overwrite=True)
    assert len(KeyframeDataset.load(tmp_path / "ds")) == 6


def test_memory_round_trip_and_damage(tmp_path):
    ds = synthetic_dataset(n=8)
    mem = ReplayMemory(capacity=50, seed=3)
    mem.add(ds.data[:5], ds.instructions_for(ds.data["episode"][:5]), "toy", 2)
    mem.save(tmp_path / "mem")
    again = ReplayMemory.load(tmp_path / "mem")
    assert len(again) == 5 and again.counts() == {"toy": 5}
    assert torch.equal(again.sample(4)["obs", "rgb"], mem.sample(4)["obs", "rgb"])
    state = json.loads((tmp_path / "mem" / "memory.json").read_text())
    (tmp_path / "mem" / "memory.json").write_text(json.dumps(dict(state, size=6)))
    with pytest.raises(DataFileError, match="6"):
        ReplayMemory.load(tmp_path / "mem")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "a temporary folder was left behind"
