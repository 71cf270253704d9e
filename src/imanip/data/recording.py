"""Record expert demonstrations of a skill as keyframe samples.

Per attempt: reset with a seed, run the scripted expert through the motion executor while
a :class:`DenseTrajectory` records every control step (no rendering), discover the
keyframes, then restore the simulator state of each frame that is stored and render the
front camera there: the frame before each keyframe (the observation the policy acts on),
plus PerAct's demo-augmentation frames, one every ``augment_every`` frames, each paired
with the next keyframe's action. Failed demos are counted and dropped, never stored.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
import torch
from tensordict import TensorDict

from ..envs.maniskill_env import ManiSkillEnv
from ..models.rotation import quaternion_to_bins
from ..models.voxelizer import point_to_voxel_index
from ..observation import low_dim_vector, timestep_feature
from ..registry import skills
from ..worker_threads import one_core
from .choices import KEYFRAME_SOURCES, VARIATION_ORDERS
from .keyframes import discover_keyframes, merge_static_keyframes
from .recovery import RECOVERY_KEY, RecoveryConfig, detours
from .maniskill_format import env_info, episode_record
from .trajectory import DenseTrajectory


@dataclass
class RecordStats:
    skill: str
    attempted: int = 0
    succeeded: int = 0
    keyframes: list = field(default_factory=list)
    failures: dict = field(default_factory=dict)  # seed -> reason
    seconds: float = 0.0
    waypoint_agreement: list = field(default_factory=list)
    #: the successful demos' dense trajectories (``record_skill(trajectories=True)``)
    trajectories: list = field(default_factory=list, repr=False)
    #: recovery detours by outcome ("ok", "moved scene", ...), with ``recovery``
    detours: dict = field(default_factory=dict)
    #: ManiSkill's ``env_info`` of the task (with ``trajectories``)
    env_info: dict = field(default_factory=dict, repr=False)

    def summary(self) -> dict:
        return dict(
            skill=self.skill,
            attempted=self.attempted,
            succeeded=self.succeeded,
            keyframes_mean=float(np.mean(self.keyframes)) if self.keyframes else 0.0,
            seconds=round(self.seconds, 2),
            failed_seeds=self.failures,
            **({"detours": dict(self.detours)} if self.detours else {}),
        )


def _flag(value) -> bool:
    """A (batched) success flag from a ManiSkill info dict as one bool."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    return bool(np.asarray(value).reshape(-1)[0])


def run_expert_dense(env, seed: int, variation: Optional[int] = None, dense: bool = False):
    """One expert episode with dense recording; returns (success, trajectory, reason).
    ``dense`` also keeps the actions and state dicts of ManiSkill's trajectory format."""
    from tensordict import TensorDict as TD

    data = {"seed": torch.tensor(seed)}
    if variation is not None:
        data["variation"] = torch.tensor(variation)
    env.reset(TD(data, []))
    base, executor = env.base, env.executor
    traj = DenseTrajectory(dense=dense)
    current = {"ignore": True}
    traj.record(base, executor.gripper_command > 0, True)

    def on_step(info):
        traj.record(base, executor.gripper_command > 0, current["ignore"])
        traj.record_step(executor.last_action, _flag(info.get("success", False)))

    executor.on_step = on_step
    reason = ""
    try:
        for wp in base.expert():
            current["ignore"] = bool(wp.ignore_collision)
            result = executor.move_to(wp.position, wp.quaternion, wp.gripper_open, wp.ignore_collision)
            traj.waypoint_ends.append(len(traj) - 1)
            traj.waypoint_targets.append((np.asarray(wp.position, dtype=np.float64).copy(),
                                          np.asarray(wp.quaternion, dtype=np.float64).copy(),
                                          bool(wp.gripper_open), bool(wp.ignore_collision)))
            if result.status.startswith(("unreachable", "plan_failed")):
                reason = result.status
                break
    finally:
        executor.on_step = None
    success = bool(base.evaluate()["success"].reshape(-1)[0])
    if not success and not reason:
        reason = "task not solved"
    return success, traj, reason


# PerAct's stop tolerance is 0.1 rad/s for RLBench's planner; ours decelerates more gently
# at the end of a path and would "stop" a centimetre or two short of the pose at 0.1.
STOPPING_DELTA = 0.05


def keyframes_of(traj: DenseTrajectory, n_arm: int = 7, delta: float = STOPPING_DELTA) -> list[int]:
    a = traj.arrays()
    keys = discover_keyframes(a["gripper_open"], a["qvel"][:, :n_arm], delta=delta)
    return merge_static_keyframes(keys, a["tcp_position"], a["tcp_quaternion"], a["gripper_open"])


def keyframe_targets(traj: DenseTrajectory, source: str = "waypoints", n_arm: int = 7):
    """Keyframe frames and the action each one stands for.

    ``waypoints``: the expert's own waypoints, labelled with what it *commanded*, so that
    executing the labels replays the demo. ``heuristic``: PerAct's discovery (the arm at
    rest or the gripper toggling) on the dense trajectory, labelled with the tool pose
    *measured* there, as one must for demos without waypoints (teleoperation). Measured
    poses lag the command wherever the gripper pushes on something (a turning tap, a
    pulled drawer), which is why the expert's commands are the default.
    """
    if source not in KEYFRAME_SOURCES:
        raise ValueError(f"keyframe source must be one of {KEYFRAME_SOURCES}, got {source!r}")
    if source == "waypoints":
        if len(traj.waypoint_targets) != len(traj.waypoint_ends) or not traj.waypoint_ends:
            raise ValueError("keyframe source 'waypoints' needs the expert's waypoints in the trajectory")
        return list(traj.waypoint_ends), list(traj.waypoint_targets)
    keys = keyframes_of(traj, n_arm)
    a = traj.arrays()
    targets = [(a["tcp_position"][k], a["tcp_quaternion"][k], bool(a["gripper_open"][k]), bool(a["ignore_collision"][k]))
               for k in keys]
    return keys, targets


def sample_frames(keyframes: list[int], augment_every: int) -> list[tuple[int, int]]:
    """(observation frame, index of the keyframe it should reach next) pairs."""
    pairs = []
    start = 0
    for j, k in enumerate(keyframes):
        frames = [start]
        if augment_every > 0:
            frames += list(range(start + augment_every, k, augment_every))
        pairs += [(f, j) for f in frames]
        start = k
    return pairs


def _sample_row(cam: dict, low_dim, target, bounds, voxel_size: int, episode: int, keyframe: int, frame: int,
                is_keyframe_obs: bool, variation: int, recovery: bool) -> TensorDict:
    position, quaternion, grip, ignore = target
    pos = torch.as_tensor(position, dtype=torch.float32)
    quat = torch.as_tensor(quaternion, dtype=torch.float32)
    return TensorDict(
        {
            "obs": TensorDict(
                {
                    "rgb": cam["rgb"],
                    "depth": cam["depth"],
                    "intrinsics": cam["intrinsics"],
                    "extrinsics": cam["extrinsics"],
                    "low_dim": low_dim,
                },
                [],
            ),
            "action": TensorDict(
                {
                    "position": pos,
                    "quaternion": quat,
                    "trans_idx": point_to_voxel_index(pos[None], bounds, voxel_size)[0].long(),
                    "rot_idx": quaternion_to_bins(quat[None])[0].long(),
                    "grip": torch.tensor(int(grip), dtype=torch.long),
                    "collision": torch.tensor(int(ignore), dtype=torch.long),
                },
                [],
            ),
            "episode": torch.tensor(episode, dtype=torch.long),
            "keyframe_idx": torch.tensor(keyframe, dtype=torch.long),
            "frame": torch.tensor(frame, dtype=torch.long),
            "is_keyframe_obs": torch.tensor(bool(is_keyframe_obs)),
            "variation": torch.tensor(int(variation), dtype=torch.long),
            RECOVERY_KEY: torch.tensor(bool(recovery)),
        },
        [],
    )


def build_samples(env, traj: DenseTrajectory, keyframes: list[int], targets: list, episode: int, augment_every: int,
                  bounds, voxel_size: int, max_keyframes: int, recovery: Optional[RecoveryConfig] = None,
                  rng: Optional[np.random.Generator] = None, detour_log: Optional[list] = None) -> TensorDict:
    """The demo's samples; with ``recovery`` its recovery samples after them (each detour's
    status appended to ``detour_log``)."""
    a = traj.arrays()
    base = env.base
    variation = int(base.variation)
    rows = []
    for frame, j in sample_frames(keyframes, augment_every):
        base.set_state(traj.sim_state[frame][None])
        cam = env.render_camera()
        qpos = a["qpos"][frame]
        # The observation at `frame` has seen j keyframes pass, as the env's timestep counts them.
        low_dim = low_dim_vector(bool(a["gripper_open"][frame]), qpos[-2:], a["tcp_position"][frame],
                                 timestep_feature(j, max_keyframes))
        rows.append(_sample_row(cam, low_dim, targets[j], bounds, voxel_size, episode, j, frame,
                                frame == 0 or frame in keyframes, variation, False))
    if recovery is not None:
        for d in detours(env, traj, keyframes, targets, recovery, rng or np.random.default_rng(recovery.seed)):
            if detour_log is not None:
                detour_log.append(d.status)
            if d.status != "ok":
                continue
            base.set_state(d.sim_state[None])
            cam = env.render_camera()
            # A rollout that has just executed (a miss of) keyframe j counts j + 1 keyframes.
            low_dim = low_dim_vector(d.gripper_open, d.qpos[-2:], d.tcp_position,
                                     timestep_feature(d.keyframe + 1, max_keyframes))
            rows.append(_sample_row(cam, low_dim, targets[d.keyframe], bounds, voxel_size, episode, d.keyframe,
                                    d.start_frame, False, variation, True))
    return torch.stack(rows)


def _attempt(env, seed: int, keyframes: str, augment_every: int, bounds, voxel_size: int, dense: bool = False,
             variation: Optional[int] = None, recovery: Optional[RecoveryConfig] = None) -> dict:
    """One expert episode on ``seed`` (in ``variation``, else the one the seed draws); its
    samples (episode index 0, renumbered later) if it succeeded, and with ``dense`` its
    trajectory in ManiSkill's terms."""
    ok, traj, reason = run_expert_dense(env, seed, variation, dense=dense)
    used = int(env.base.variation)  # the one given, else the one the seed drew
    if not ok:
        return dict(seed=seed, variation=used, ok=False, reason=reason)
    keys, targets = keyframe_targets(traj, keyframes, env.executor.n_arm)
    # One offset stream per demo, whichever worker records it.
    rng = None if recovery is None else np.random.default_rng([recovery.seed, seed, used])
    td = build_samples(env, traj, keys, targets, 0, augment_every, bounds, voxel_size, env.max_keyframes,
                       recovery=recovery, rng=rng, detour_log=(log := []))
    out = dict(seed=seed, variation=used, ok=True, samples=td, instruction=env.base.instruction, keyframes=keys,
               agreement=_agreement(keyframes_of(traj, env.executor.n_arm), traj.waypoint_ends), detours=log)
    if dense:
        out["trajectory"] = episode_record(traj, seed, used, env.base.control_mode, keys, targets)
    return out


def _attempt_scene(env, seed: int, keyframes: str, augment_every: int, bounds, voxel_size: int, dense: bool = False,
                   per_scene: int = 1, recovery: Optional[RecoveryConfig] = None,
                   variation_order: str = "drawn") -> list[dict]:
    """The scene of ``seed`` in the variation it draws (``variation_order="cycled"``: in
    variation ``seed % count``) and, with ``per_scene`` > 1, in the next ``per_scene - 1``
    variations too (the layout is the seed's in every one)."""
    count = type(env.base).num_variations()
    named = seed % count if variation_order == "cycled" else None
    first = _attempt(env, seed, keyframes, augment_every, bounds, voxel_size, dense, variation=named,
                     recovery=recovery)
    out = [first]
    for j in range(1, min(per_scene, count)):
        out.append(_attempt(env, seed, keyframes, augment_every, bounds, voxel_size, dense,
                            variation=(first["variation"] + j) % count, recovery=recovery))
    return out


def _make_env(env_id: str, env_kwargs: Optional[dict]):
    return ManiSkillEnv(env_id, obs_mode="state", action_mode="keyframe", **(env_kwargs or {}))


def _record_block(env_id, seeds, keyframes, augment_every, voxel_size, env_kwargs, dense=False,
                  per_scene=1, recovery=None, variation_order="drawn") -> list[dict]:
    """A worker process: attempts on consecutive seeds with its own environment."""
    one_core()
    env = _make_env(env_id, env_kwargs)
    try:
        return [r for s in seeds
                for r in _attempt_scene(env, s, keyframes, augment_every, env.bounds.as_tuple(), voxel_size, dense,
                                        per_scene, recovery, variation_order)]
    finally:
        env.close()


def record_skill(
    skill: str,
    episodes: int,
    seed: int = 0,
    augment_every: int = 10,
    voxel_size: int = 100,
    max_attempts: Optional[int] = None,
    env_kwargs: Optional[dict] = None,
    progress: Optional[Callable[[int, int], None]] = None,
    keyframes: str = "waypoints",
    workers: int = 1,
    trajectories: bool = False,
    variations_per_scene: int = 1,
    recovery: Optional[RecoveryConfig] = None,
    variation_order: str = "drawn",
):
    """Record ``episodes`` successful demos; returns (samples TensorDict, meta, stats).

    ``variations_per_scene`` > 1 records every scene (seed) in that many variations: the
    one the seed draws and the next ones. Demos of one layout that differ only in the
    instruction leave the policy one way to tell them apart, reading it; with one
    variation per scene it can learn each layout's answer by heart instead
    (docs/results.md).

    ``variation_order="cycled"`` records seed ``s`` in variation ``s % count`` instead of the
    one the seed draws, so 20 demos of a skill with 20 variations name each once (as
    RLBench records per variation, and as the evaluation cycles them); drawn variations
    left 8 of close_jar's 20 colours unnamed in 20 demos, words a policy that learns its
    vocabulary from the demos never sees.

    With ``trajectories`` the successful demos' dense trajectories (every joint command and
    simulator state, in ManiSkill's terms) are kept in ``stats.trajectories``, for
    :func:`~imanip.data.maniskill_format.write_trajectories`.

    The demos are those of the first ``episodes`` seeds from ``seed`` on whose expert run
    succeeds, whatever ``workers`` is: with several workers, processes attempt blocks of
    consecutive seeds side by side and the results are taken in seed order.

    With ``recovery`` each demo also gets recovery samples (:mod:`imanip.data.recovery`):
    states a few centimetres off each keyframe, labelled with that keyframe, marked by the
    ``recovery`` column; ``meta["recovery"]`` holds the configuration and the counts.
    """

    if episodes <= 0:
        raise ValueError(f"record: --episodes must be positive, got {episodes}")
    if keyframes not in KEYFRAME_SOURCES:
        raise ValueError(f"record: keyframes must be one of {KEYFRAME_SOURCES}, got {keyframes!r}")
    if workers < 1:
        raise ValueError(f"record: workers must be >= 1, got {workers}")
    if int(variations_per_scene) != variations_per_scene or variations_per_scene < 1:
        raise ValueError(f"record: variations_per_scene must be a positive integer, got {variations_per_scene!r}")
    per_scene = int(variations_per_scene)
    if variation_order not in VARIATION_ORDERS:
        raise ValueError(f"record: variation_order must be one of {VARIATION_ORDERS}, got {variation_order!r}")
    suite = skills()
    env_id = suite.env_id(skill)
    skill_name = suite.classes[skill].skill_name if skill in suite.classes else skill
    env = _make_env(env_id, env_kwargs)
    bounds = env.bounds.as_tuple()
    stats = RecordStats(skill=skill_name)
    max_attempts = max_attempts or max(3 * episodes, episodes + 10)
    chunks, seeds, variations, instructions, episode_keyframes = [], [], [], [], []
    t0 = time.perf_counter()
    pool = None
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))

    def attempts(block):
        if pool is None:
            for s in block:  # one at a time, so progress moves with every demo
                yield from _attempt_scene(env, s, keyframes, augment_every, bounds, voxel_size, trajectories, per_scene,
                                          recovery, variation_order)
            return
        parts = [block[w::workers] for w in range(workers)]
        futures = [pool.submit(_record_block, env_id, part, keyframes, augment_every, voxel_size, env_kwargs,
                               trajectories, per_scene, recovery, variation_order)
                   for part in parts if part]
        # sorted() is stable: a scene's variations keep their order
        yield from sorted((r for f in futures for r in f.result()), key=lambda r: r["seed"])

    s = seed
    try:
        while stats.succeeded < episodes and stats.attempted < max_attempts:
            need = -(-(episodes - stats.succeeded) // per_scene)  # scenes still needed, rounded up
            block = list(range(s, s + max(1, min(max(need, workers), (max_attempts - stats.attempted) // per_scene))))
            for r in attempts(block):
                if stats.succeeded >= episodes:
                    break  # later seeds of the block are not used, nor counted
                stats.attempted += 1
                if r["ok"]:
                    td = r["samples"]
                    td["episode"] = torch.full_like(td["episode"], stats.succeeded)
                    chunks.append(td)
                    seeds.append(r["seed"])
                    variations.append(r["variation"])
                    instructions.append(r["instruction"])
                    episode_keyframes.append(r["keyframes"])
                    stats.keyframes.append(len(r["keyframes"]))
                    stats.waypoint_agreement.append(r["agreement"])
                    for status in r["detours"]:
                        stats.detours[status] = stats.detours.get(status, 0) + 1
                    if trajectories:
                        stats.trajectories.append(r["trajectory"])
                    stats.succeeded += 1
                else:
                    key = r["seed"] if per_scene == 1 else f"{r['seed']}/{r['variation']}"
                    stats.failures[key] = r["reason"]
                if progress is not None:
                    progress(stats.succeeded, stats.attempted)
            s = block[-1] + 1
    finally:
        if pool is not None:
            pool.shutdown()
    stats.seconds = time.perf_counter() - t0
    if trajectories:
        stats.env_info = env_info(env._gym, env_id)
    if stats.succeeded < episodes:
        env.close()
        raise RuntimeError(
            f"record {skill_name}: only {stats.succeeded} of {episodes} demos succeeded in {stats.attempted} attempts "
            f"(failures: {stats.failures})"
        )
    samples = torch.cat(chunks)
    meta = dict(
        skill=skill_name,
        env_id=env_id,
        episodes=stats.succeeded,
        seeds=seeds,
        variations=variations,
        variations_per_scene=per_scene,
        variation_order=variation_order,
        instructions=instructions,
        keyframes=episode_keyframes,
        keyframe_source=keyframes,
        augment_every=augment_every,
        voxel_size=voxel_size,
        bounds=list(bounds),
        camera=camera_meta(env),
        attempted=stats.attempted,
        failed_seeds={str(k): v for k, v in stats.failures.items()},
        waypoint_agreement=float(np.mean(stats.waypoint_agreement)),
        max_keyframes=env.max_keyframes,
        recovery=None if recovery is None else dict(recovery.as_meta(), samples=int(samples[RECOVERY_KEY].sum()),
                                                    detours=dict(stats.detours)),
    )
    env.close()
    return samples, meta, stats


def camera_meta(env) -> dict:
    """The front camera of ``env`` as plain numbers (a dataset's ``meta["camera"]``)."""
    c = env.camera
    return dict(eye=list(c.eye), target=list(c.target), width=c.width, height=c.height, fov=c.fov,
                near=c.near, far=c.far)


def _agreement(keyframes: list[int], waypoint_ends: list[int], tol: int = 12) -> float:
    """Fraction of expert waypoints matched by a discovered keyframe within ``tol`` frames."""
    if not waypoint_ends:
        return 1.0
    keys = np.asarray(keyframes)
    hits = sum(bool(len(keys)) and np.min(np.abs(keys - w)) <= tol for w in waypoint_ends)
    return hits / len(waypoint_ends)
