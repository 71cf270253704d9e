"""Files are data: what the project writes and reads back, and how.

Every file the project writes is one of

- JSON (configurations, metadata, results, growth logs, sampler states);
- ``torch.save`` of tensors, numbers, strings, lists and dicts only, read back with
  ``torch.load(weights_only=True)``, which refuses any other Python object (a pickle that
  would run code is an error, not an execution);
- ``.npy`` columns read with ``numpy.load(allow_pickle=False)`` (datasets, memories).

Writes go to a unique temporary name beside the target and are renamed over it, so a
crash leaves the old file or the new one, never half of one, and two writers never share a
temporary file. A weights file gets a JSON sidecar (``<name>.json``) with its SHA-256, so a
file corrupted on disk or in transit is refused instead of producing NaN poses; without a
sidecar, the CRC-32 that torch's zip archive keeps of every entry catches the same damage.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import struct
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Optional

import torch


class DataFileError(ValueError):
    """A file that exists but cannot be used: the message names it and says why."""


# -- atomic writes ------------------------------------------------------------------------

@contextmanager
def temp_beside(path: str | os.PathLike, suffix: str = ".tmp"):
    """Yield a unique temporary file name beside ``path`` (ending in ``suffix``, for
    writers that pick a format by extension); it replaces ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    # mkstemp makes the file private (0600); the renamed file gets the usual permissions.
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_folder(path: str | os.PathLike):
    """Yield a unique temporary folder beside ``path``; on success it replaces ``path``
    (whatever was there is removed), on failure it is removed and ``path`` is untouched."""
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    path = Path(path)
    with temp_beside(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | os.PathLike, doc: Any) -> Path:
    return atomic_write_text(path, json.dumps(doc, indent=1))


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` of plain data (checked first: a non-data object is a bug here, not
    something to write into a file that ``load_tensors`` would then refuse)."""
    check_plain(obj, str(path))
    path = Path(path)
    with temp_beside(path) as tmp:
        torch.save(obj, tmp)
    return path


def check_plain(obj: Any, where: str = "object", _path: str = "") -> None:
    """Raise TypeError unless ``obj`` is tensors, numbers, strings, None, lists, tuples and
    string-keyed dicts all the way down."""
    if obj is None or isinstance(obj, (bool, int, float, str, torch.Tensor)):
        return
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            check_plain(v, where, f"{_path}[{i}]")
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"{where}: key {k!r} at {_path or '/'} is a {type(k).__name__}, not a string")
            check_plain(v, where, f"{_path}/{k}")
        return
    raise TypeError(f"{where}: {_path or '/'} holds a {type(obj).__module__}.{type(obj).__name__}, "
                    "which a data file cannot carry (tensors, numbers, strings, lists, dicts only)")


# -- reads --------------------------------------------------------------------------------

def load_tensors(path: str | os.PathLike, what: str = "checkpoint") -> Any:
    """A file written by :func:`atomic_torch_save`, with one clear error for anything else."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {what}")
    if path.stat().st_size == 0:
        raise DataFileError(f"{path}: empty file, not a {what}")
    _refuse_json(path, what)
    verify_checksum(path, what)
    check_archive(path, what)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise DataFileError(
            f"{path}: holds pickled Python objects, which imanip does not load (unpickling can run code); "
            f"it was written by an older imanip or by something else: re-create the {what} "
            f"({str(exc).splitlines()[0][:160]})"
        ) from None
    # Random bytes reach the legacy unpickler, which fails in many ways (IndexError,
    # KeyError, struct.error ...): every one of them is a damaged file.
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, IndexError, KeyError, TypeError,
            AttributeError, struct.error, MemoryError, OverflowError) as exc:
        first = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        raise DataFileError(f"{path}: truncated or not a {what} written by torch.save ({first})") from None


def _refuse_json(path: Path, what: str) -> None:
    """A JSON file given where a torch file belongs (most often the sidecar ``policy.json``
    for ``policy.pt``) would otherwise be reported as a pickle."""
    with open(path, "rb") as f:
        head = f.read(64).lstrip()
    if not head.startswith((b"{", b"[")):
        return
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return
    described = path.parent / doc["file"] if isinstance(doc, dict) and isinstance(doc.get("file"), str) \
        else path.with_suffix(".pt")
    if described != path and described.is_file():
        raise DataFileError(f"{path}: a JSON file, the description of {described}, not a {what}; pass {described}")
    raise DataFileError(f"{path}: a JSON file, not a {what} (a {what} is a file torch.save wrote, such as policy.pt)")


def check_archive(path: str | os.PathLike, what: str = "checkpoint") -> None:
    """Every entry of torch's zip archive against its CRC-32: bytes damaged inside a tensor
    would otherwise load as weights, and a file without a sidecar has no checksum of its own.
    One read of the file (tens of milliseconds for 10 MB); a file that is no zip archive is
    left to ``torch.load`` to judge."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        return
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, struct.error) as exc:
        raise DataFileError(f"{path}: damaged {what}: its zip archive cannot be read ({exc})") from None
    if bad is not None:
        # torch names the archive's top folder after the file it first wrote: show the entry within.
        raise DataFileError(f"{path}: corrupted {what}: entry {bad.split('/', 1)[-1]} fails its CRC-32 check "
                            "(the file changed after it was written)")


def read_json(path: str | os.PathLike, what: str = "JSON file", required: Iterable[str] = ()) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {what}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataFileError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise DataFileError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    missing = [k for k in required if k not in doc]
    if missing:
        raise DataFileError(f"{path}: missing key(s) {missing} (a {what} needs {list(required)})")
    return doc


# -- checksums ----------------------------------------------------------------------------

def sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sidecar(path: str | os.PathLike) -> Path:
    """``policy.pt`` -> ``policy.json``: the readable description of a weights file."""
    return Path(path).with_suffix(".json")


def save_described(obj: Any, path: str | os.PathLike, doc: dict) -> Path:
    """``atomic_torch_save(obj, path)`` plus its JSON sidecar ``doc`` with the checksum.

    The sidecar is written first and also names the checksum of the file it replaces, so a
    crash between the two renames leaves a pair that still verifies (the older file)."""
    check_plain(obj, str(path))
    path = Path(path)
    side = sidecar(path)
    previous = None
    if side.is_file() and path.is_file():
        try:
            previous = json.loads(side.read_text()).get("sha256")
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            previous = None
    with temp_beside(path) as tmp:
        torch.save(obj, tmp)
        atomic_write_json(side, dict(doc, file=path.name, sha256=sha256(tmp), previous_sha256=previous))
    return path


def verify_checksum(path: str | os.PathLike, what: str = "checkpoint") -> Optional[dict]:
    """The sidecar's content when there is one and ``path`` matches its checksum."""
    side = sidecar(path)
    if not side.is_file():
        return None
    doc = read_json(side, f"description of {Path(path).name}")
    if doc.get("file") not in (None, Path(path).name) or "sha256" not in doc:
        return doc
    got = sha256(path)
    if got not in (doc["sha256"], doc.get("previous_sha256")):
        raise DataFileError(
            f"{path}: corrupted {what}: its SHA-256 is {got[:16]}..., {side.name} expects {doc['sha256'][:16]}... "
            "(the file changed after it was written)"
        )
    return doc


# -- run folders --------------------------------------------------------------------------

LOCK = ".lock"


class FolderLocked(RuntimeError):
    pass


@contextmanager
def folder_lock(folder: str | os.PathLike):
    """Keep a second process out of ``folder`` while this one works in it.

    An ``fcntl`` lock (released by the kernel when the process dies, so a killed run
    never leaves a stale lock behind) on ``folder/.lock``, which records the holder's pid.
    """
    import fcntl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    f = open(folder / LOCK, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "another process"
        f.close()
        raise FolderLocked(f"{folder}: in use by pid {holder}; wait for it or choose another --out") from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    try:
        yield folder
    finally:
        f.close()


def claim_output(folder: str | os.PathLike, owned: Iterable[str], overwrite: bool = False,
                 command: str = "this command", resumable: bool = False,
                 resume_flag: Optional[str] = "--resume") -> Path:
    """Make ``folder`` ready for a command that writes the entries ``owned``.

    An empty or missing folder is fine. Otherwise, unless ``overwrite``: entries other than
    ``owned`` are never touched (the command refuses, naming them), and entries ``owned``
    are refused too unless the command is ``resumable`` into them. ``overwrite`` deletes
    only the ``owned`` entries, never anything else. A refusal names ``resume_flag`` (the
    option that continues the earlier work; None for a command that cannot) and --overwrite.
    """
    import shutil

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder}: exists and is not a folder")
    owned = set(owned)
    present = sorted(p.name for p in folder.iterdir() if p.name != LOCK) if folder.is_dir() else []
    foreign = [n for n in present if n not in owned and not n.startswith(".")]
    ours = [n for n in present if n in owned]
    if foreign:
        shown = ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")
        raise FileExistsError(f"{folder}: holds files {command} did not write ({shown}); choose an empty --out")
    if ours and overwrite:
        for name in ours:
            p = folder / name
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    elif ours and not resumable:
        again = f"pass {resume_flag} to continue it, --overwrite to replace it" if resume_flag \
            else "pass --overwrite to replace it"
        raise FileExistsError(f"{folder}: already holds {', '.join(ours)} from an earlier {command}; "
                              f"{again}, or choose another --out")
    folder.mkdir(parents=True, exist_ok=True)
    return folder
