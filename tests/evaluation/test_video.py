"""Rollout videos: dense frames from the executor's control steps, captioned, written, read back."""

from types import SimpleNamespace

import numpy as np
import torch

from imanip.evaluation.video import CAPTION_PX, SCALE, RolloutRecorder, caption, plain_text, read_video


class FakeEnv:
    """What the recorder touches: a camera, an executor with a step hook, the control rate."""

    def __init__(self):
        self.executor = SimpleNamespace(on_step=None)
        self.base = SimpleNamespace(control_freq=20)
        self.t = 0

    def render_camera(self):
        self.t += 1
        return {"rgb": torch.full((3, 32, 48), (10 * self.t) % 255, dtype=torch.uint8)}

    def control_steps(self, n):
        for _ in range(n):
            self.executor.on_step({})


def test_caption_upscales_and_adds_a_band():
    out = caption(torch.zeros(3, 32, 48, dtype=torch.uint8), ["open the drawer", "keyframe 1/25"])
    assert out.shape == (32 * SCALE + CAPTION_PX, 48 * SCALE, 3) and out.dtype == np.uint8
    assert out[:CAPTION_PX].max() > 20, "no caption text was drawn"


def test_recorder_films_between_keyframes_and_holds_the_outcome(tmp_path):
    env = FakeEnv()
    rec = RolloutRecorder(env, "open the drawer", max_keyframes=5, every=2).attach()
    rec.snapshot()
    env.control_steps(10)  # one keyframe's motion: 10 control steps -> 5 frames
    rec.keyframe = 1
    env.control_steps(6)
    path = rec.finish(True, "", tmp_path / "ep.mp4")
    assert env.executor.on_step is None, "the hook stays attached after the episode"
    hold = int(round(1.0 * rec.fps))
    assert rec.fps == 10.0 and len(rec.frames) == 1 + 5 + 3 + hold
    video = read_video(path)
    assert video.shape[0] == len(rec.frames) and video.shape[1] == 3
    assert video.shape[2:] == (32 * SCALE + CAPTION_PX, 48 * SCALE)


def test_captions_get_the_instruction_text_not_a_tensordict_repr():
    from tensordict import NonTensorData, NonTensorStack, TensorDict

    td = TensorDict({"instruction": NonTensorData("turn left tap")}, batch_size=[])
    assert plain_text(td.get("instruction")) == "turn left tap"
    batched = TensorDict({"instruction": NonTensorData("turn left tap", batch_size=[1])}, batch_size=[1])
    assert plain_text(batched.get("instruction")) == "turn left tap"
    assert plain_text(NonTensorStack(NonTensorData("a"), NonTensorData("b"))) == "a | b"
    assert plain_text("open the drawer") == "open the drawer" and plain_text(["one"]) == "one"
    rec = RolloutRecorder(FakeEnv(), td.get("instruction"), max_keyframes=5)
    assert rec.instruction == "turn left tap"
