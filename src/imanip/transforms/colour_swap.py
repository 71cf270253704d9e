"""Colour swap: the named colour and another one in the scene exchange their looks and names.

For a skill whose instruction names a colour ("slide the block to red target", "close the blue
jar"): the named colour ``X`` and another colour ``Y`` present in the same image trade their
pixels (every pixel of ``X`` takes ``Y``'s look and the other way round) and the instruction
says ``Y``. The result is a demo of another colour arrangement with the same motion: the
target object is where it was, now ``Y``, and the instruction asks for ``Y``.

What it teaches, and what it cannot: the motion does not depend on which colours the scene's
objects wear, only on which one is named. It does not make the instruction necessary: the
target stays where it was, so a network that maps each layout to its demo's target (ignoring
the words) fits the swapped samples as well as the real ones. Only demos of one layout with
different targets (paired demos, ``variations_per_scene``) or a contrast on the instruction
(:mod:`imanip.objectives.instruction_contrast`) force the words to be read. Measured on
slide_block's continual stage (docs/results.md): no gain in closed loop.

A pixel belongs to colour ``c`` when each channel lies within ``tolerance`` of ``c``'s rendered
look. The look is predicted from the albedo the scene gives the object (the suite's palette):
``gain * albedo ** (1 / 2.2)``, the renderer's sRGB output under the suite's lighting
(``gain`` 0.9 measured on slide_block's squares: red 224, green 160, blue 224, yellow
224/224 against 229, 168, 229, 229/229 predicted). Achromatic palette entries (grey, white,
black, silver) are left out: the robot, the table and the background would match them. A
swapped pixel keeps its shading: it moves by the difference of the two looks.

Samples whose instruction names no palette colour, or whose image shows no other palette
colour with at least ``min_pixels`` pixels, pass unchanged; the others are swapped with
probability ``probability``. The action is never touched.
"""

from __future__ import annotations

import re
from typing import Mapping, Optional, Sequence

import torch
from tensordict import NonTensorStack, TensorDictBase
from tensordict.utils import NestedKey

from ..data.batches import instruction_list
from .base import GeneratorState
from .mirror import swap_words

#: sRGB output of an albedo of one under the suite's lighting (measured, see above)
DEFAULT_GAIN = 0.9
DEFAULT_TOLERANCE = 0.16
DEFAULT_MIN_PIXELS = 12
#: palette entries whose channels differ by less than this are achromatic and never swapped
MIN_CHROMA = 0.3


def rendered_look(albedo: Sequence[float], gain: float = DEFAULT_GAIN) -> tuple[float, float, float]:
    """The predicted (r, g, b) in [0, 1] of a surface of that linear albedo."""
    rgb = [float(c) for c in albedo[:3]]
    if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
        raise ValueError(f"rendered_look: albedo must be three values in [0, 1], got {list(albedo)!r}")
    return tuple(gain * c ** (1 / 2.2) for c in rgb)


def chromatic(palette: Mapping[str, Sequence[float]]) -> dict[str, tuple]:
    """The palette's entries with a colour of their own (channels at least ``MIN_CHROMA`` apart)."""
    return {name: tuple(rgb[:3]) for name, rgb in palette.items() if max(rgb[:3]) - min(rgb[:3]) >= MIN_CHROMA}


class ColourSwap(GeneratorState):
    """Callable on a policy batch (:func:`~imanip.data.batches.to_policy_batch`'s layout, uint8
    ``("obs", "colors")`` of shape (B, 3, H, W)); returns a new TensorDict.

    Args:
        palette: colour word -> albedo (r, g, b[, a]) in [0, 1], as the scenes paint them.
        probability: the chance that an eligible sample is swapped.
        tolerance: per-channel distance (in [0, 1]) within which a pixel has a colour's look.
        min_pixels: the pixels a colour needs in an image to count as present.
        gain: see :func:`rendered_look`.
        generator: a ``torch.Generator`` for reproducible draws.
    """

    state_key = "colour_swap"

    def __init__(self, palette: Mapping[str, Sequence[float]], *, probability: float = 0.5,
                 tolerance: float = DEFAULT_TOLERANCE, min_pixels: int = DEFAULT_MIN_PIXELS,
                 gain: float = DEFAULT_GAIN, generator: Optional[torch.Generator] = None,
                 colors_key: NestedKey = ("obs", "colors")):
        if not 0.0 <= float(probability) <= 1.0:
            raise ValueError(f"ColourSwap: probability must lie in [0, 1], got {probability!r}")
        if not 0.0 < float(tolerance) < 0.5:
            raise ValueError(f"ColourSwap: tolerance must lie in (0, 0.5), got {tolerance!r}")
        if int(min_pixels) < 1:
            raise ValueError(f"ColourSwap: min_pixels must be >= 1, got {min_pixels!r}")
        colours = chromatic(palette)
        if len(colours) < 2:
            raise ValueError(f"ColourSwap: the palette needs two chromatic colours to swap, got {sorted(palette)}")
        self.names = sorted(colours)
        self.looks = torch.tensor([rendered_look(colours[n], gain) for n in self.names], dtype=torch.float32)
        self.probability = float(probability)
        self.tolerance = float(tolerance)
        self.min_pixels = int(min_pixels)
        self.generator = generator
        self.colors_key = colors_key
        self._word = re.compile(r"\b(" + "|".join(re.escape(n) for n in self.names) + r")\b", re.IGNORECASE)

    def named(self, text: str) -> Optional[int]:
        """The index of the one palette colour ``text`` names (None: none, or several)."""
        found = {m.group(0).lower() for m in self._word.finditer(text)}
        return self.names.index(found.pop()) if len(found) == 1 else None

    def masks(self, image: torch.Tensor) -> torch.Tensor:
        """(C, H, W) bool: which pixels of one uint8 (3, H, W) image have each colour's look."""
        rgb = image.float().div(255.0)
        return ((rgb[None] - self.looks[:, :, None, None]).abs() <= self.tolerance).all(1)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        if self.colors_key not in td.keys(include_nested=True):
            raise ValueError(f"ColourSwap: missing key {self.colors_key!r}")
        colors = td.get(self.colors_key)
        if colors.dim() != 4 or colors.shape[1] != 3 or colors.dtype != torch.uint8:
            raise ValueError(f"ColourSwap: {self.colors_key!r} must be uint8 (B, 3, H, W), got "
                             f"{colors.dtype} {tuple(colors.shape)}")
        texts = instruction_list(td)
        b = colors.shape[0]
        # one draw of each per sample, eligible or not, so a sample's fate does not depend on
        # its neighbours in the batch
        coins = torch.rand(b, generator=self.generator) < self.probability
        picks = torch.rand(b, generator=self.generator)
        out = td.copy()
        new_colors, new_texts, changed = colors.clone(), list(texts), False
        for i in range(b):
            x = self.named(texts[i])
            if x is None or not bool(coins[i]):
                continue
            masks = self.masks(colors[i])
            present = [c for c in range(len(self.names))
                       if c != x and int(masks[c].sum()) >= self.min_pixels]
            if not present or int(masks[x].sum()) < self.min_pixels:
                continue
            y = present[min(int(picks[i] * len(present)), len(present) - 1)]
            rgb = colors[i].float()
            shift = (self.looks[y] - self.looks[x]).mul(255.0)[:, None, None]
            swapped = torch.where(masks[x][None], rgb + shift, rgb)
            swapped = torch.where(masks[y][None], rgb - shift, swapped)
            new_colors[i] = swapped.round().clamp(0, 255).to(torch.uint8)
            new_texts[i] = swap_words(texts[i], ((self.names[x], self.names[y]),))
            changed = True
        if changed:
            out.set(self.colors_key, new_colors)
            out["instruction"] = NonTensorStack.from_list(new_texts)
        return out
