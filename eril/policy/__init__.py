"""Keyframe policies: the interface the energy regulariser needs, and the built-in policies.

One folder per policy (``eril/policy/<name>/``: ``configuration_<name>.py`` +
``modeling_<name>.py``), found by :mod:`eril.policy.factory`. This module stays free of torch
so that the command line can list the policies without loading it.
"""

from __future__ import annotations

from pathlib import Path

DEFAULT_POLICY = "object_frame"  # the strongest baseline


def registered_policies() -> list[str]:
    """Names of the policy folders (the default first), without importing them."""
    here = Path(__file__).parent
    names = sorted(p.name for p in here.iterdir() if p.is_dir() and (p / f"configuration_{p.name}.py").exists())
    return sorted(names, key=lambda n: n != DEFAULT_POLICY)
