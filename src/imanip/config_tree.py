"""The experiment's configuration as a tree of sections, reached by dotted keys.

An experiment is set by flat keys (``steps=800``, ``policy=cpu``: what recipes and
``--set`` have always used) and by dotted ones, ``section.name``, that reach every field
of the parts it builds, as LeRobot's configs do::

    imanip run recipes/quickstart.py --set train.ema_decay=0.999 --set policy.conv_norm=group

The sections (:data:`SECTIONS`) name the experiment keys each one holds: ``train.steps`` is
the experiment's ``steps``, ``policy.size`` its ``policy``. ``train.*`` also reaches every
other :class:`~imanip.training.trainer.TrainConfig` field and ``policy.*`` every
:class:`~imanip.models.config.PolicyConfig` field; each is checked by its owner (the
dataclass's own checks) before any demo is recorded, and a wrong key is refused naming the
allowed ones. Recipes may also give a section as a dict (``train={"ema_decay": 0.999}``).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Mapping


def _layout():
    """Derived from the sections' dataclasses (imanip.config_sections), nothing kept by hand:
    (section -> {name: flat key} of its closed fields, section -> the flat key of its open
    field, flat key -> (section, field name), flat key -> type)."""
    from .config_sections import SECTION_TYPES, flat_key

    sections, opened, flat, types = {}, {}, {}, {}
    for section, cls in SECTION_TYPES.items():
        hints = typing.get_type_hints(cls)
        sections[section] = {}
        for f in dataclasses.fields(cls):
            key = flat_key(f)
            flat[key], types[key] = (section, f.name), hints[f.name]
            if f.metadata.get("open"):
                opened[section] = key
            else:
                sections[section][f.name] = key
    return sections, opened, flat, types


#: section -> the experiment keys it holds, by their name inside the section;
#: the experiment's field that holds a section's remaining fields (their owner's);
#: flat key -> (section, field); flat key -> its type
SECTIONS, OPEN_SECTIONS, FLAT, FLAT_TYPES = _layout()

#: owner fields that the experiment sets itself, with the key that sets them
OWNED_ELSEWHERE = {
    "train": {"seed": "seeds (one run per seed)"},
    "policy": {"scene_bounds": "the recorded demos' workspace", "proprio_dim": "the recorded demos' low_dim"},
}


def owner(section: str):
    """The dataclass whose fields ``section.*`` reaches beyond the experiment's own keys."""
    if section == "train":
        from .training.trainer import TrainConfig

        return TrainConfig
    if section == "policy":
        from .models.config import PolicyConfig

        return PolicyConfig
    return None


def owner_fields(section: str, without=None) -> dict[str, Any]:
    """Field name -> type of ``section``'s owner, without the fields set elsewhere and those
    in ``without`` (default: the experiment keys the section holds)."""
    cls = owner(section)
    if cls is None:
        return {}
    hints = typing.get_type_hints(cls)
    skip = set(OWNED_ELSEWHERE.get(section, {})) | set(SECTIONS[section] if without is None else without)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init and f.name not in skip}


def allowed(section: str) -> list[str]:
    return sorted(set(SECTIONS[section]) | set(owner_fields(section)))


def place(key: str) -> tuple[str, str]:
    """A dotted key -> (where it lives: a flat experiment key or an open section's field
    name, the field). Raises naming the allowed keys."""
    section, _, name = key.partition(".")
    if section not in SECTIONS:
        raise ValueError(f"--set {key}: unknown section {section!r}; the sections are {sorted(SECTIONS)}")
    if not name or "." in name:
        raise ValueError(f"--set {key}: expected {section}.NAME, one of {allowed(section)}")
    if name in SECTIONS[section]:
        return "flat", SECTIONS[section][name]
    if name in OWNED_ELSEWHERE.get(section, {}):
        raise ValueError(f"--set {key}: set by {OWNED_ELSEWHERE[section][name]}, not by a key")
    if name in owner_fields(section):
        return OPEN_SECTIONS[section], name
    raise ValueError(f"--set {key}: unknown key; {section}.* takes {allowed(section)}")


def coerce_field(key: str, text: str, kind) -> Any:
    """``--set section.name=text`` as the owner field's type (``none`` for an optional one;
    comma-separated values for a tuple)."""
    args = typing.get_args(kind)
    optional = type(None) in args
    if optional and text.lower() in ("none", "null", ""):
        return None
    if optional:
        kind = next(a for a in args if a is not type(None))
    origin = typing.get_origin(kind) or kind
    try:
        if kind is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if kind in (int, float, str):
            return kind(text)
        if origin in (tuple, list):
            inner = [a for a in typing.get_args(kind) if a is not Ellipsis]
            cast = inner[0] if inner and inner[0] in (int, float, str) else parse_number
            return origin(cast(t.strip()) for t in text.split(",") if t.strip())
        if kind is dict or origin is dict:
            raise ValueError
        return parse_number(text)
    except ValueError:
        name = getattr(kind, "__name__", str(kind))
        raise ValueError(f"--set {key}={text}: expected {name}{' or none' if optional else ''}") from None


def kind_of(default) -> Any:
    """The type a key without a declared one takes from its default (a recipe's own keys):
    ``[0]`` -> ``list[int]``, ``["a"]`` or ``[]`` -> ``list[str]``, ``None`` -> any number or text."""
    if isinstance(default, (list, tuple)):
        inner = type(default[0]) if default and isinstance(default[0], (bool, int, float, str)) else str
        return list[inner]
    if isinstance(default, (bool, int, float, str)):
        return type(default)
    return Any


def parse_number(text: str):
    """An int, else a float, else the text itself."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def unfold(data: Mapping) -> dict:
    """Flat keys as they are; dotted keys and section dicts (``train={...}``, ``policy={...}``,
    ``policy_overrides={...}``) moved to where they live, values already typed. The result is
    what :class:`~imanip.experiment_config.ExperimentConfig` takes."""
    out: dict = {}
    opened: dict = {field: {} for field in OPEN_SECTIONS.values()}
    by_field = {field: section for section, field in OPEN_SECTIONS.items()}
    for key, value in data.items():
        section = by_field.get(key, key)
        if section in SECTIONS and isinstance(value, Mapping):
            items = [(f"{section}.{k}", v) for k, v in value.items()]
        elif "." in key:
            items = [(key, value)]
        else:
            out[key] = value
            continue
        for dotted, v in items:
            where, name = place(dotted)
            if where == "flat":
                out[name] = v
            else:
                opened[where][name] = v
    out.update(opened)
    return out


def check_owner(section: str, values: Mapping, build) -> None:
    """Let the owner check ``values``: ``build()`` makes the owner with them and raises on a
    bad one; the error names the section's keys."""
    try:
        build()
    except (TypeError, ValueError) as exc:
        keys = ", ".join(f"{section}.{k}" for k in values)
        raise ValueError(f"{keys or section}: {exc}") from None


def split_pair(item: str) -> tuple[str, str]:
    """``key=value`` -> (key, value), stripped: how every ``--set`` is read."""
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--set {item!r}: expected key=value")
    return key.strip(), value.strip()


def stage_options(pairs, flags: Mapping[str, str], command: str) -> tuple[dict, dict]:
    """``--set train.X=V`` / ``--set policy.X=V`` of a single-stage command (``imanip train``)
    -> (TrainConfig options, PolicyConfig options), typed by their fields. ``flags`` maps the
    fields the command has flags for to those flags: such a field is refused naming its flag."""
    opened = {"train": {}, "policy": {}}
    for pair in pairs:
        key, text = split_pair(pair)
        section, _, name = key.partition(".")
        if section not in opened or not name:
            raise ValueError(f"{command}: --set {pair!r}: expected train.NAME=VALUE or policy.NAME=VALUE")
        if name in flags.get(section, {}):
            raise ValueError(f"{command}: --set {key}: use {flags[section][name]}")
        if name in OWNED_ELSEWHERE.get(section, {}):
            raise ValueError(f"{command}: --set {key}: set by {OWNED_ELSEWHERE[section][name]}, not by a key")
        fields = owner_fields(section, without=flags.get(section, {}))
        if name not in fields:
            raise ValueError(f"{command}: --set {key}: unknown key; {section}.* takes {sorted(fields)}")
        if name in opened[section]:
            # the later one would win unseen: a typo in a long command line, most likely
            raise ValueError(f"{command}: --set {key} is given twice")
        opened[section][name] = coerce_field(key, text, fields[name])
    return opened["train"], opened["policy"]
