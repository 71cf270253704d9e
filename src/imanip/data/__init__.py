"""Demonstrations and memory: keyframe discovery, recording, datasets."""

from .keyframes import discover_keyframes, merge_static_keyframes

__all__ = ["discover_keyframes", "merge_static_keyframes"]
