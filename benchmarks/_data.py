"""A dataset for the learning benchmarks: the one given, or a small fresh one in a temp dir."""

from __future__ import annotations

import tempfile
from pathlib import Path

from eril.data.collect import CollectConfig, collect
from eril.data.filtering import filter_dataset


def benchmark_dataset(path: str | None, tasks: list[str], demos: int = 30) -> Path:
    if path:
        return Path(path)
    out = Path(tempfile.mkdtemp(prefix="eril-bench-")) / "demos"
    collect(CollectConfig(tasks=tasks, demos=demos, out=str(out), workers=1), command="benchmark")
    filter_dataset(out, plots=False)
    return out
