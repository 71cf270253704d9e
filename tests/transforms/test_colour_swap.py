import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from imanip.training.trainer import TrainConfig
from imanip.transforms import ColourSwap, transforms_for
from imanip.transforms.colour_swap import rendered_look

PALETTE = {"red": (1.0, 0.0, 0.0, 1.0), "green": (0.0, 0.5, 0.0, 1.0), "blue": (0.0, 0.0, 1.0, 1.0),
           "gray": (0.5, 0.5, 0.5, 1.0)}
WOOD = (150, 90, 55)


def _look(name):
    return [round(255 * c) for c in rendered_look(PALETTE[name])]


def _image(patches):
    """A (3, 16, 16) uint8 image of wood with 4x4 patches of the named colours at the given corners."""
    img = torch.tensor(WOOD, dtype=torch.uint8)[:, None, None].repeat(1, 16, 16)
    for name, (r, c) in patches.items():
        img[:, r:r + 4, c:c + 4] = torch.tensor(_look(name), dtype=torch.uint8)[:, None, None]
    return img


def _batch(images, texts):
    b = len(texts)
    td = TensorDict({"obs": TensorDict({"colors": torch.stack(images)}, [b]),
                     "action": TensorDict({"trans_idx": torch.arange(b * 3).reshape(b, 3)}, [b])}, [b])
    td["instruction"] = NonTensorStack.from_list(list(texts))
    return td


def test_the_named_colour_and_another_one_trade_looks_and_words():
    img = _image({"red": (0, 0), "green": (8, 8)})
    swap = ColourSwap(PALETTE, probability=1.0, generator=torch.Generator().manual_seed(0))
    out = swap(_batch([img], ["slide the block to red target"]))
    assert out["instruction"][0] == "slide the block to green target"
    got = out["obs", "colors"][0]
    # where red was is now green and the other way round; the wood is untouched
    assert got[:, 1, 1].tolist() == _look("green")
    assert got[:, 9, 9].tolist() == _look("red")
    assert torch.equal(got[:, 4:8, 0:8], img[:, 4:8, 0:8])
    # the motion is the same demo's
    assert torch.equal(out["action", "trans_idx"], torch.arange(3).reshape(1, 3))


def test_a_swapped_pixel_keeps_its_shading():
    img = _image({"red": (0, 0), "blue": (8, 8)})
    img[:, 0, 0] = torch.tensor([200, 10, 12], dtype=torch.uint8)  # a darker red pixel
    out = ColourSwap(PALETTE, probability=1.0, generator=torch.Generator().manual_seed(0))(
        _batch([img], ["the red one"]))
    shift = torch.tensor(_look("blue")) - torch.tensor(_look("red"))
    assert out["obs", "colors"][0][:, 0, 0].tolist() == (torch.tensor([200, 10, 12]) + shift).clamp(0, 255).tolist()


def test_samples_with_nothing_to_swap_pass_unchanged():
    lone = _image({"red": (0, 0)})  # no other colour in the scene
    pair = _image({"red": (0, 0), "green": (8, 8)})
    batch = _batch([lone, pair, pair], ["the red one", "open the top drawer", "the red and the green one"])
    out = ColourSwap(PALETTE, probability=1.0, generator=torch.Generator().manual_seed(0))(batch)
    assert list(out["instruction"]) == list(batch["instruction"])
    assert torch.equal(out["obs", "colors"], batch["obs", "colors"])


def test_achromatic_palette_entries_are_never_swapped():
    swap = ColourSwap(PALETTE, probability=1.0)
    assert "gray" not in swap.names
    img = _image({"red": (0, 0)})
    img[:, 8:12, 8:12] = torch.tensor(_look("gray"), dtype=torch.uint8)[:, None, None]
    out = swap(_batch([img], ["the red one"]))
    assert out["instruction"][0] == "the red one"


def test_probability_and_stream_resume():
    img = _image({"red": (0, 0), "green": (8, 8), "blue": (0, 8)})
    batch = _batch([img] * 64, ["the red one"] * 64)
    a = ColourSwap(PALETTE, probability=0.5, generator=torch.Generator().manual_seed(3))
    first = a(batch)
    swapped = sum(t != "the red one" for t in first["instruction"])
    assert 16 < swapped < 48
    assert {t for t in first["instruction"]} <= {"the red one", "the green one", "the blue one"}
    state = a.state_dict()
    b = ColourSwap(PALETTE, probability=0.5, generator=torch.Generator().manual_seed(99))
    b.load_state_dict(state)
    assert list(a(batch)["instruction"]) == list(b(batch)["instruction"])


def test_refusals_name_the_problem():
    with pytest.raises(ValueError, match="probability"):
        ColourSwap(PALETTE, probability=1.5)
    with pytest.raises(ValueError, match="two chromatic colours"):
        ColourSwap({"red": (1, 0, 0), "gray": (0.5, 0.5, 0.5)})
    swap = ColourSwap(PALETTE)
    with pytest.raises(ValueError, match="uint8"):
        swap(_batch([_image({}).float()], ["the red one"]))
    with pytest.raises(ValueError, match="colour_swap"):
        TrainConfig(colour_swap=-0.1)


def test_the_stage_builds_it_from_the_config_and_the_suite_palette():
    cfg = TrainConfig(colour_swap=0.5, augment=False)
    built = transforms_for(cfg, [-0.3, -0.3, 0.0, 0.3, 0.3, 0.6], 8, 7, seed=0, palette=PALETTE)
    assert [type(t).__name__ for t in built] == ["ColourSwap"]
    assert built[0].state_key == "colour_swap"
    with pytest.raises(ValueError, match="palette"):
        transforms_for(cfg, [-0.3, -0.3, 0.0, 0.3, 0.3, 0.6], 8, 7, seed=0, palette={})
    assert transforms_for(TrainConfig(augment=False), [-0.3, -0.3, 0.0, 0.3, 0.3, 0.6], 8, 7, seed=0) == []


def test_the_shipped_suite_declares_its_palette():
    from imanip.registry import skills

    colors = skills().colors
    assert {"red", "green", "blue", "yellow"} <= set(colors)
