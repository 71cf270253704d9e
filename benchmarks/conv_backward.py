"""What the policy's largest 3D convolutions cost in a training step, by pass: forward, the
input gradient and the weight gradient, each alone, channels-last and contiguous; prints
one JSON object.

    python benchmarks/conv_backward.py --threads 2 --batch 4

The shapes are the ``cpu`` size's full-resolution layers (32^3 voxels): the two fusions
of skip and up-sampled features (32 -> 16 channels, the UNet's up path and the decoder)
and the stem (10 -> 16). ``torch.profiler`` on the training step puts the backward of the
two fusions first; this splits it, to tell which half a faster kernel would have to beat.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from imanip.hardware import hardware

SHAPES = {"fusion_32_to_16": (32, 16), "stem_10_to_16": (10, 16)}


def median_ms(fn, repeats: int) -> float:
    for _ in range(2):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return round(statistics.median(times) * 1e3, 2)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--side", type=int, default=32)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = {"hardware": hardware(), "batch": args.batch, "side": args.side, "layers": {}}
    one = [1, 1, 1]
    for name, (cin, cout) in SHAPES.items():
        g = torch.Generator().manual_seed(0)
        w = torch.randn(cout, cin, 3, 3, 3, generator=g)
        row = {}
        for layout in ("channels_last", "contiguous"):
            fmt = torch.channels_last_3d if layout == "channels_last" else torch.contiguous_format
            x = torch.randn(args.batch, cin, *(args.side,) * 3, generator=g).contiguous(memory_format=fmt)
            grad = torch.randn(args.batch, cout, *(args.side,) * 3, generator=g).contiguous(memory_format=fmt)

            def backward(mask):
                return torch.ops.aten.convolution_backward(grad, x, w, [cout], one, one, one, False, [0, 0, 0], 1, mask)

            row[layout] = {
                "forward_ms": median_ms(lambda: torch.mkldnn_convolution(x, w, None, one, one, one, 1), args.repeats),
                "input_grad_ms": median_ms(lambda: backward([True, False, False]), args.repeats),
                "weight_grad_ms": median_ms(lambda: backward([False, True, True]), args.repeats),
            }
            row[layout]["weight_grad_over_forward"] = round(row[layout]["weight_grad_ms"] / row[layout]["forward_ms"], 2)
        out["layers"][name] = row
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
