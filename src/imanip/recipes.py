"""Loading recipe files and applying ``--set key=value`` overrides.

A recipe is a Python file with ``CONFIG`` (its defaults), ``BUDGETS`` (``smoke``, ``cpu``
and ``paper`` presets that override CONFIG) and ``main(config, out, resume)``. Overrides
are checked against the known keys and coerced to the type of the default; dotted keys
(``train.ema_decay``, ``policy.conv_norm``) reach the configuration tree's sections
(:mod:`imanip.config_tree`).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from . import config_tree
from .experiment_config import EXPERIMENT_KEYS, ExperimentConfig, coerce

BUDGET_NAMES = ("smoke", "cpu", "paper")


def load_recipe(path: str | Path):
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recipe {path}: no such file")
    spec = importlib.util.spec_from_file_location(f"imanip_recipe_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # noqa: BLE001 - a broken recipe is the user's file, say so
        raise ValueError(f"recipe {path}: failed to load ({type(exc).__name__}: {exc})") from exc
    for attr in ("CONFIG", "BUDGETS", "main"):
        if not hasattr(module, attr):
            raise ValueError(f"recipe {path}: defines no {attr} (a recipe needs CONFIG, BUDGETS and main)")
    missing = [b for b in BUDGET_NAMES if b not in module.BUDGETS]
    if missing:
        raise ValueError(f"recipe {path}: BUDGETS lacks {missing}")
    return module


def resolve_config(recipe, sets: list[str]) -> dict:
    cfg = dict(recipe.CONFIG)
    pairs = []
    for item in sets:
        pairs.append(config_tree.split_pair(item))
    for key, value in pairs:
        if key == "budget":
            cfg["budget"] = value
    budget = cfg.get("budget", "cpu")
    if budget not in recipe.BUDGETS:
        raise ValueError(f"--set budget={budget}: allowed budgets are {list(recipe.BUDGETS)}")
    cfg.update(recipe.BUDGETS[budget])
    for key, value in pairs:
        if key == "budget":
            continue
        if "." in key:
            where, name = config_tree.place(key)
            if where == "flat":
                cfg[name] = coerce(name, value, cfg.get(name, EXPERIMENT_KEYS.get(name)))
            else:
                kind = config_tree.owner_fields(key.split(".")[0])[name]
                cfg[where] = dict(cfg.get(where) or {}, **{name: config_tree.coerce_field(key, value, kind)})
            continue
        if key not in cfg:
            for section in config_tree.OPEN_SECTIONS:
                if key in config_tree.owner_fields(section):
                    raise ValueError(f"--set {key}: not an experiment key; it is set as {section}.{key}")
            raise ValueError(f"--set {key}: unknown key; allowed keys: {', '.join(sorted(cfg))} "
                             f"(and section.name for {sorted(config_tree.SECTIONS)}: --print-config shows them)")
        cfg[key] = coerce(key, value, cfg[key])
    # Checked now (names, ranges), not after the first stage has trained.
    ExperimentConfig.from_dict(cfg)
    return cfg


def flag_pairs(argv: list[str], command: str) -> list[str]:
    """Command-line flags named after experiment keys -> ``key=value`` pairs for
    :func:`resolve_config`: ``--steps 800``, ``--probe-at=0,200``, ``--train.ema-decay 0.999``;
    a flag without a value (``--augment``) is ``true``. The keys (and their types) are the
    experiment's own, so a flag needs no table: a wrong one is refused as ``--set`` refuses it."""
    pairs, i = [], 0
    while i < len(argv):
        item = argv[i]
        if not item.startswith("--") or item == "--":
            raise ValueError(f"{command}: {item!r}: expected --KEY VALUE (an experiment key, e.g. --steps 800)")
        name, sep, value = item[2:].partition("=")
        if not sep:
            if i + 1 < len(argv) and not argv[i + 1].startswith("--"):
                value, i = argv[i + 1], i + 1
            else:
                value = "true"
        section, dot, rest = name.rpartition(".")
        pairs.append(f"{section}{dot}{rest.replace('-', '_')}={value}")
        i += 1
    return pairs
