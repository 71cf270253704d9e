"""Rollout videos at the control rate, captioned with what a reader needs to judge them.

A keyframe policy acts a few times per episode; between two predictions the motion
executor drives the arm for tens of control steps. :class:`RolloutRecorder` hooks the
executor's per-control-step callback and renders the front camera every ``every`` steps,
so a video shows the motion, not a slide show of keyframes. Each frame is upscaled and
gets a caption band: the instruction, the keyframe count, and at the end the outcome.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from ..files import temp_beside

CAPTION_PX = 30
SCALE = 2
#: seconds the outcome frame is held at the end of a video
HOLD_S = 1.0


def caption(frame: torch.Tensor | np.ndarray, lines: Sequence[str], colour=(255, 255, 255)) -> np.ndarray:
    """A (3, H, W) or (H, W, 3) uint8 frame, upscaled ``SCALE``x, under a caption band: (H', W', 3)."""
    from PIL import Image, ImageDraw

    img = frame.numpy() if isinstance(frame, torch.Tensor) else np.asarray(frame)
    if img.ndim == 3 and img.shape[0] == 3 and img.shape[-1] != 3:
        img = img.transpose(1, 2, 0)
    h, w = img.shape[:2]
    big = Image.fromarray(np.ascontiguousarray(img.astype(np.uint8))).resize((w * SCALE, h * SCALE), Image.NEAREST)
    canvas = Image.new("RGB", (w * SCALE, h * SCALE + CAPTION_PX), (20, 20, 20))
    canvas.paste(big, (0, CAPTION_PX))
    draw = ImageDraw.Draw(canvas)
    for i, line in enumerate(lines[:2]):
        draw.text((4, 2 + 13 * i), _fit(line, w * SCALE), fill=colour)
    return np.asarray(canvas)


def _fit(text: str, width_px: int, char_px: int = 6) -> str:
    limit = max(4, width_px // char_px)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def plain_text(value) -> str:
    """The string a TensorDict's non-tensor entry holds: ``td.get("instruction")`` is a
    ``NonTensorData`` (``.data``) or, for a batch, a ``NonTensorStack`` (``.tolist()``), whose
    ``str()`` is their repr, not the text."""
    if not isinstance(value, (str, bytes)):
        value = value.tolist() if hasattr(value, "tolist") else getattr(value, "data", value)
    while isinstance(value, (list, tuple)) and len(value) == 1:  # a batch of one episode
        value = value[0]
    if isinstance(value, (list, tuple)):
        return " | ".join(plain_text(v) for v in value)
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    return str(value)


def write_video(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float) -> Path:
    """(H, W, 3) uint8 frames -> an H.264 mp4 (written to a temporary name, then renamed)."""
    import imageio

    path = Path(path)
    with temp_beside(path, suffix=path.suffix) as tmp:
        # macro_block_size=1: our 256x286 frames are not multiples of 16.
        imageio.mimsave(str(tmp), list(frames), fps=fps, macro_block_size=1)
    return path


def read_video(path: str | os.PathLike) -> torch.Tensor:
    """An mp4 as a (T, 3, H, W) uint8 tensor (for a TorchRL logger's ``log_video``)."""
    import imageio

    frames = imageio.mimread(str(path), memtest=False)
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).contiguous()


class RolloutRecorder:
    """Collects captioned frames of one episode from an env's executor callback."""

    def __init__(self, env, instruction, max_keyframes: int, every: int = 2):
        if every < 1:
            raise ValueError(f"RolloutRecorder: every must be >= 1, got {every}")
        self.env = env
        self.instruction = plain_text(instruction)
        self.max_keyframes = max_keyframes
        self.every = every
        self.keyframe = 0
        self.frames: list[np.ndarray] = []
        self._steps = 0

    @property
    def fps(self) -> float:
        return float(getattr(self.env.base, "control_freq", 20)) / self.every

    def _status(self) -> str:
        return f"keyframe {self.keyframe}/{self.max_keyframes}"

    def snapshot(self, rgb: Optional[torch.Tensor] = None) -> None:
        rgb = self.env.render_camera()["rgb"] if rgb is None else rgb
        self.frames.append(caption(rgb, [self.instruction, self._status()]))

    def on_step(self, _info) -> None:
        self._steps += 1
        if self._steps % self.every == 0:
            self.snapshot()

    def attach(self) -> "RolloutRecorder":
        if self.env.executor is None:
            raise ValueError("RolloutRecorder: the env has no keyframe executor to follow")
        self.env.executor.on_step = self.on_step
        return self

    def detach(self) -> None:
        if self.env.executor is not None:
            self.env.executor.on_step = None

    def finish(self, success: bool, reason: str, path: str | os.PathLike) -> Path:
        """Hold a captioned outcome frame, then write the video."""
        self.detach()
        outcome = "success" if success else f"failure: {reason or 'not solved'}"
        colour = (120, 255, 120) if success else (255, 120, 120)
        last = caption(self.env.render_camera()["rgb"], [self.instruction, f"{self._status()} - {outcome}"], colour)
        self.frames += [last] * max(1, int(round(HOLD_S * self.fps)))
        return write_video(self.frames, path, self.fps)
