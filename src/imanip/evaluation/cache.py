"""Closed-loop results kept on disk, keyed by what decides their episodes.

An evaluation's seeds are fixed, so evaluating the same policy on the same episodes
repeats the first result exactly. A study run in pieces (one process per method, a
resumed run) still evaluates the base policy they share in every piece, each time
for minutes of simulation: :class:`EvalCache` keeps every result in a folder, one
readable JSON file per (policy, skill, episodes), and the later pieces read it instead.

The policy enters the key through :func:`outputs_fingerprint`, what it answers rather than
what it weighs: iManip's growth (zero-gated prompts, extra W_Q/W_K columns, copied heads)
changes the weights and leaves every answer bit-identical, and an unchanged policy should
not be evaluated again. The rest of the key is the episodes asked for (count, seeds,
keyframe horizon, fallback decoding, the executor's settings with its defaults resolved), a
digest of the code that runs an episode (:func:`evaluation_code_digest`: the environment
adapter, the executor, the rollout loop, the suite's skill modules), where the policy runs
(device, autocast dtype, threads), the simulator's versions and :data:`EVAL_VERSION`. A
change to any of them is a miss, so a stored result is never read for other code: the key
goes stale by itself, and :data:`EVAL_VERSION` is left for what no file shows (a changed
dependency the version numbers do not name).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import re
import warnings
from functools import lru_cache
from pathlib import Path
from typing import Callable, Optional

import torch
from tensordict import NonTensorStack, TensorDict

from ..files import DataFileError, atomic_write_json, read_json
from .rollout import EVAL_SEED_BASE

#: Part of every key. Bump it whenever what an episode does changes: the rollout loop and
#: its stop rules (imanip.evaluation.rollout), fallback decoding, the keyframe executor, a
#: skill's scene, variations or success check. Results of the older code then stop
#: matching instead of being read as if the new code had produced them.
EVAL_VERSION = 2

#: the files of this package (relative to ``imanip/``) that run an episode besides the policy;
#: the suite's own skill modules are added per skill
EVALUATION_CODE = ("envs", "evaluation/rollout.py", "evaluation/candidates.py", "models/actions.py",
                   "worker_threads.py")

#: how every episode's forward passes run (imanip.worker_threads): one torch, one BLAS thread
EPISODE_THREADS = dict(torch=1, blas=1)

#: the packages whose versions enter the key: physics, rendering and the motion planner
#: decide an episode as much as the policy does
SIMULATOR_PACKAGES = ("mani_skill", "sapien", "mplib")

#: the probe: points per row, its generator's seed, and the box used for a policy that
#: does not name its scene bounds (the environment's default workspace)
PROBE_POINTS = 4096
PROBE_SEED = 0
PROBE_BOUNDS = (-0.32, -0.32, -0.01, 0.32, 0.32, 0.63)


def outputs_fingerprint(module, skill: str) -> str:
    """A digest of what decides ``module``'s episodes of ``skill``: its outputs on a fixed
    probe, one row per instruction of the skill's variations.

    Outputs rather than weights: growth that leaves every output bit-identical (new
    prompts behind zero gates, new W_Q/W_K columns, per-skill heads copied from the shared
    decoder) then finds the evaluation of the policy it grew from, while any change of the
    weights that matters moves some output on random scenes, and a fingerprint that changes
    for nothing only costs a fresh evaluation (a miss is always safe). The probe's rows run
    one at a time on one thread, as the evaluation workers run the episodes' observations,
    so neither the batch nor the process's thread count enters the digest. Machines whose
    float arithmetic differs (another CPU, a GPU, bf16 autocast) get other fingerprints
    for the same weights, which is right: their episodes may differ too.

    A policy (:class:`~imanip.models.policy.VoxelPolicyModule` or its
    :class:`~imanip.models.policy.VoxelPolicy`) is probed; an evaluation wrapper
    (ensemble, guidance) is fingerprinted by what rebuilds it
    (:func:`imanip.models.digest.policy_digest`), under a prefix of its own so the two kinds
    never collide. The module's train/eval modes are restored afterwards."""
    from .guidance import skill_instructions
    from ..models.policy import VoxelPolicy, VoxelPolicyModule

    if isinstance(module, VoxelPolicy):
        module = VoxelPolicyModule(module)
    if not isinstance(module, VoxelPolicyModule):
        from ..models.digest import policy_digest

        return f"weights:{policy_digest(module)}"
    cfg = module.policy.config
    bounds = tuple(float(b) for b in getattr(cfg, "scene_bounds", None) or PROBE_BOUNDS)
    instructions = skill_instructions([skill])[skill]
    probe = dict(seed=PROBE_SEED, points=PROBE_POINTS, bounds=list(bounds), low_dim=int(cfg.proprio_dim),
                 instructions=instructions)
    h = hashlib.sha256(json.dumps(probe, sort_keys=True).encode())
    device = next(module.parameters()).device
    g = torch.Generator().manual_seed(PROBE_SEED)
    lo, hi = torch.tensor(bounds[:3]), torch.tensor(bounds[3:])
    modes = [(m, m.training) for m in module.modules()]
    threads = torch.get_num_threads()
    module.eval()
    # One thread, as the evaluation workers run: a process's thread count changes the last
    # bits of a CPU forward pass, and would otherwise split one policy into several.
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            for text in instructions:
                points = lo + torch.rand(1, PROBE_POINTS, 3, generator=g) * (hi - lo)
                colors = torch.rand(1, PROBE_POINTS, 3, generator=g)
                low_dim = torch.rand(1, cfg.proprio_dim, generator=g) * 2 - 1
                obs = TensorDict(dict(points=points, colors=colors, low_dim=low_dim,
                                      point_mask=torch.ones(1, PROBE_POINTS, dtype=torch.bool)), [1])
                td = TensorDict(dict(obs=obs), [1], device=device)
                td["instruction"] = NonTensorStack.from_list([text])
                out = module(td)
                for key in sorted(module.out_keys, key=str):
                    value = out.get(key).detach().cpu().contiguous()
                    h.update(f"<{key}:{value.dtype}:{list(value.shape)}>".encode())
                    h.update(value.reshape(-1).view(torch.uint8).numpy().tobytes())
    finally:
        torch.set_num_threads(threads)
        for m, training in modes:
            m.training = training
    return f"outputs:{h.hexdigest()}"


def _code_files(skill: str) -> list[Path]:
    root = Path(__file__).resolve().parents[1]
    files = []
    for rel in EVALUATION_CODE:
        path = root / rel
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    from ..registry import skills as suite

    # the skill's package: its module and the helpers beside it (shared scenes, colours)
    source = inspect.getsourcefile(suite().skill_class(skill))
    if source is not None:
        files += sorted(Path(source).resolve().parent.rglob("*.py"))
    return files


@lru_cache(maxsize=None)
def evaluation_code_digest(skill: str) -> str:
    """A digest of the source of everything that runs an episode of ``skill`` besides the
    policy (:data:`EVALUATION_CODE` and the skill's own package), read once per process."""
    h = hashlib.sha256()
    for path in _code_files(skill):
        h.update(f"<{path.name}>".encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def executor_settings(executor: Optional[dict] = None) -> dict:
    """The keyframe executor's settings as an episode runs them: its defaults, then ``executor``."""
    from ..envs.executor import KeyframeExecutor

    params = inspect.signature(KeyframeExecutor.__init__).parameters
    settings = {n: p.default for n, p in params.items() if p.default is not inspect.Parameter.empty}
    unknown = sorted(set(executor or {}) - set(settings))
    if unknown:
        raise ValueError(f"evaluation: unknown executor settings {unknown}; known: {sorted(settings)}")
    settings.update(executor or {})
    return settings


def runtime_fields(module) -> dict:
    """Where a policy's forward passes run in an evaluation: device, autocast dtype, threads."""
    from ..models.autocast import autocast_dtype
    from ..models.policy import VoxelPolicy, VoxelPolicyModule

    policy = module.policy if isinstance(module, VoxelPolicyModule) else module
    try:
        device = next(policy.parameters()).device
    except (StopIteration, AttributeError):
        device = torch.device("cpu")
    dtype = None
    if isinstance(policy, VoxelPolicy):
        found = autocast_dtype(policy.config.autocast, device)
        dtype = None if found is None else str(found)
    return dict(device=str(device), autocast=dtype, threads=dict(EPISODE_THREADS), torch=torch.__version__)


def simulator_versions() -> dict:
    from ..doctor import package_version

    return {name: package_version(name) for name in SIMULATOR_PACKAGES}


def key_fields(fingerprint: str, skill: str, episodes: int, seed_base: int = EVAL_SEED_BASE,
               max_keyframes: int = 25, candidates: int = 1, executor: Optional[dict] = None,
               runtime: Optional[dict] = None) -> dict:
    """Everything an evaluation's result depends on, as plain JSON data (what a cache file
    stores beside its result, and compares on reading). ``runtime``: :func:`runtime_fields`
    of the policy evaluated."""
    fields = dict(fingerprint=str(fingerprint), skill=str(skill), episodes=int(episodes), seed_base=int(seed_base),
                  max_keyframes=int(max_keyframes), candidates=int(candidates),
                  executor=executor_settings(executor), code=evaluation_code_digest(str(skill)),
                  runtime=dict(runtime) if runtime else None, simulator=simulator_versions(),
                  eval_version=EVAL_VERSION)
    # As JSON reads them back (tuples become lists), so a stored key compares equal.
    return json.loads(json.dumps(fields, sort_keys=True))


class EvalCache:
    """Results of :func:`~imanip.evaluation.evaluate_skills` per skill in ``folder``, one
    JSON file each (``<folder>/<skill>/<key>.json``, the key's fields beside the result).

    A file that cannot be read, or that answers another question than the one asked, is a
    miss with a warning naming it (through ``log`` when given): never an error, never a
    wrong result. Writes are atomic, so processes may share a folder."""

    def __init__(self, folder: str | Path, log: Optional[Callable[[str], None]] = None):
        self.folder = Path(folder)
        self.log = log
        self.hits = 0
        self.misses = 0

    def path(self, fingerprint: str, skill: str, episodes: int, **settings) -> Path:
        """The file that holds (or would hold) the result for these key fields."""
        return self._file(key_fields(fingerprint, skill, episodes, **settings))

    def _file(self, fields: dict) -> Path:
        digest = hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()
        return self.folder / re.sub(r"[^\w.-]", "_", fields["skill"]) / f"{digest}.json"

    def get(self, fingerprint: str, skill: str, episodes: int, **settings) -> Optional[dict]:
        """The stored result for these key fields (see :func:`key_fields` for
        ``settings``), or None."""
        fields = key_fields(fingerprint, skill, episodes, **settings)
        path = self._file(fields)
        result = self._read(path, fields) if path.is_file() else None
        if result is None:
            self.misses += 1
        else:
            self.hits += 1
        return result

    def put(self, fingerprint: str, skill: str, episodes: int, result: dict, **settings) -> Path:
        """Store ``result`` (one skill's answer, plain JSON data) under these key fields."""
        fields = key_fields(fingerprint, skill, episodes, **settings)
        return atomic_write_json(self._file(fields), dict(key=fields, result=dict(result)))

    def _read(self, path: Path, fields: dict) -> Optional[dict]:
        try:
            doc = read_json(path, "evaluation cache entry", required=("key", "result"))
        except (DataFileError, OSError) as exc:
            return self._warn(f"{exc}")
        if doc["key"] != fields:
            stored = doc["key"] if isinstance(doc["key"], dict) else {}
            differ = sorted(k for k in set(fields) | set(stored) if stored.get(k) != fields.get(k))
            return self._warn(f"{path}: its key fields {differ} are not the ones asked for")
        result, episodes = doc["result"], fields["episodes"]
        if not isinstance(result, dict):
            return self._warn(f"{path}: its result is a {type(result).__name__}, not a skill's evaluation")
        if not isinstance(result.get("success"), (int, float)) or result.get("episodes") != episodes:
            return self._warn(f"{path}: its result is not an evaluation of {episodes} episodes (expected a 'success' "
                              f"rate and episodes={episodes}, got success={result.get('success')!r}, "
                              f"episodes={result.get('episodes')!r})")
        return result

    def _warn(self, message: str) -> None:
        message = f"evaluation cache: ignoring {message}; evaluating anew"
        if self.log is not None:
            self.log(message)
        else:
            warnings.warn(message, RuntimeWarning, stacklevel=3)
        return None
