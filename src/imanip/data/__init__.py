"""Demonstrations and memory: keyframe discovery, recording, datasets."""

__all__ = ["discover_keyframes", "merge_static_keyframes"]


def __getattr__(name):
    # Loaded on first use, so that light submodules (``choices``) import without numpy.
    if name in __all__:
        from . import keyframes

        return getattr(keyframes, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
