"""The ``imanip`` command line."""

from __future__ import annotations

import argparse
import json
import sys


def _cmd_doctor(args) -> int:
    from .doctor import format_report, run_checks

    report = run_checks()
    if args.json:
        print(json.dumps(report.as_dict()))
    else:
        print(format_report(report))
    return 0 if report.ok else 1


def _cmd_smoke(args) -> int:
    from .doctor import SimulatorUnavailable
    from .smoke import run_smoke

    try:
        result = run_smoke(out=args.out, seed=args.seed, task=args.task)
    except SimulatorUnavailable as exc:
        print(f"imanip smoke: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result))
    return 0 if result["success"] else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="imanip", description="Skill-incremental learning for robotic manipulation")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("doctor", help="check versions, the Vulkan render device and CUDA")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_doctor)

    p = sub.add_parser("smoke", help="a rendered scripted rollout on PickCube-v1")
    p.add_argument("--task", default="PickCube-v1")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="folder for the rendered frames (PNG)")
    p.set_defaults(func=_cmd_smoke)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
