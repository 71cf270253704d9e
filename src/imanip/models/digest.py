"""A policy's fingerprint: equal digests, the same policy (config, growth, weights)."""

from __future__ import annotations

import hashlib
import json

import torch

from .factory import policy_state


def policy_digest(module) -> str:
    """A fingerprint of what rebuilds a policy (:func:`~imanip.models.factory.policy_state`:
    config, growth and weights, or an evaluation wrapper's members and settings); equal
    digests: the same policy."""
    h = hashlib.sha1()

    def feed(value):
        if torch.is_tensor(value):
            # Raw bytes (any dtype, bfloat16 included).
            h.update(value.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(value, dict):
            for key in sorted(value):
                h.update(f"<{key}>".encode())
                feed(value[key])
        elif isinstance(value, (list, tuple)):
            h.update(b"[")
            for item in value:
                feed(item)
            h.update(b"]")
        else:
            h.update(json.dumps(value).encode())

    feed(policy_state(module))
    return h.hexdigest()
