"""A TensorDict on disk as one ``.npy`` file per key, read back memory-mapped.

TorchRL's ``ReplayBuffer.dumps/loads`` and TensorDict's ``memmap/load_memmap`` both keep
metadata the loader unpickles (``prefetch.pkl``, non-tensor leaves), so a planted file runs
code on load. This layout holds nothing but arrays: ``numpy.load(allow_pickle=False)``
reads each column, ``columns.json`` lists key, dtype and shape, and every column is checked
against that list and the expected row count before anything reads a row, so a truncated
file is an error, never a zero-filled image.

Columns are opened copy-on-write: a batch may be modified in memory, the file never is.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from tensordict import TensorDict

from ..files import DataFileError, atomic_write_json, read_json

INDEX = "columns.json"
LAYOUT = "imanip.columns/1"

#: torch dtypes numpy can hold as they are (bfloat16 is stored as float32 and cast back)
_NUMPY = {torch.uint8: np.uint8, torch.int8: np.int8, torch.int16: np.int16, torch.int32: np.int32,
          torch.int64: np.int64, torch.float16: np.float16, torch.float32: np.float32, torch.float64: np.float64,
          torch.bool: np.bool_}


def in_memory(rows) -> TensorDict:
    """Rows of a dataset (memory-mapped) or of a replay buffer as a plain in-memory
    TensorDict, without the buffer's ``index`` column."""
    rows = rows.exclude("index") if "index" in rows.keys() else rows
    return rows.to_tensordict() if hasattr(rows, "to_tensordict") else rows


def _file_name(key: tuple) -> str:
    return ".".join(key) + ".npy"


def write_columns(data: TensorDict, folder: str | os.PathLike) -> Path:
    """Write ``data`` (batch dims first) under ``folder`` (which must not hold columns yet)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    rows = int(data.batch_size[0]) if data.batch_dims else 0
    for key in sorted(data.keys(include_nested=True, leaves_only=True), key=lambda k: (k,) if isinstance(k, str) else k):
        key = (key,) if isinstance(key, str) else tuple(key)
        value = data.get(key)
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"write_columns: {'/'.join(key)} is a {type(value).__name__}, only tensors are stored")
        dtype = value.dtype
        stored = value.detach().cpu()
        if dtype == torch.bfloat16:
            stored = stored.float()
        elif dtype not in _NUMPY:
            raise TypeError(f"write_columns: {'/'.join(key)} has dtype {dtype}, which the layout cannot store")
        array = stored.contiguous().numpy()
        np.save(folder / _file_name(key), array, allow_pickle=False)
        entries.append(dict(key=list(key), dtype=str(dtype).removeprefix("torch."), shape=list(array.shape)))
    atomic_write_json(folder / INDEX, dict(layout=LAYOUT, rows=rows, columns=entries))
    return folder


def read_columns(folder: str | os.PathLike, rows: Optional[int] = None, required: tuple = ()) -> TensorDict:
    """The TensorDict ``write_columns`` wrote, memory-mapped; ``rows`` (from the caller's own
    metadata) must match every column's length."""
    folder = Path(folder)
    index = read_json(folder / INDEX, "column index", required=("layout", "rows", "columns"))
    if index["layout"] != LAYOUT:
        raise DataFileError(f"{folder / INDEX}: layout {index['layout']!r}, this version reads {LAYOUT!r}")
    n = int(index["rows"])
    if rows is not None and n != int(rows):
        raise DataFileError(f"{folder / INDEX}: holds {n} rows, the metadata says {rows}")
    keys = [tuple(e.get("key", ())) for e in index["columns"]]
    missing = [k for k in required if ((k,) if isinstance(k, str) else tuple(k)) not in keys]
    if missing:
        raise DataFileError(f"{folder}: missing column(s) {['/'.join((k,) if isinstance(k, str) else k) for k in missing]}")
    out = TensorDict({}, batch_size=[n])
    for entry in index["columns"]:
        key = tuple(entry["key"])
        file = folder / _file_name(key)
        if not file.is_file():
            raise DataFileError(f"{file}: missing (listed in {INDEX})")
        try:
            array = np.load(file, mmap_mode="c", allow_pickle=False)
        except ValueError as exc:
            # numpy says "mmap length is greater than file size" for a cut file and refuses
            # object arrays (pickles) here: both are not our data.
            raise DataFileError(f"{file}: truncated or not a plain array ({exc})") from None
        except OSError as exc:
            raise DataFileError(f"{file}: unreadable ({exc})") from None
        want = [int(s) for s in entry["shape"]]
        if list(array.shape) != want or (array.shape and array.shape[0] != n):
            raise DataFileError(f"{file}: shape {list(array.shape)}, {INDEX} says {want} ({n} rows)")
        dtype = getattr(torch, entry["dtype"], None)
        if not isinstance(dtype, torch.dtype):
            raise DataFileError(f"{folder / INDEX}: unknown dtype {entry['dtype']!r} for {'/'.join(key)}")
        stored = np.float32 if dtype == torch.bfloat16 else _NUMPY.get(dtype)
        if array.dtype != stored:
            raise DataFileError(f"{file}: dtype {array.dtype}, {INDEX} says {entry['dtype']}")
        tensor = torch.from_numpy(array) if array.size else torch.empty(array.shape, dtype=dtype)
        out.set(key, tensor.to(dtype) if dtype == torch.bfloat16 else tensor)
    return out


def is_columns(folder: str | os.PathLike) -> bool:
    return (Path(folder) / INDEX).is_file()

