"""Work units for the Ray tests (a module Ray's worker processes import: tests/ is on their path)."""

import os
from pathlib import Path


def flaky(job: tuple[str, int, int]) -> int:
    """Fails (kills its worker process) on the first ``fails`` tries of a unit, then returns its value.

    job = (directory for the try counter, unit id, fails)."""
    directory, unit, fails = job
    counter = Path(directory) / f"tries-{unit}"
    tries = int(counter.read_text()) + 1 if counter.exists() else 1
    counter.write_text(str(tries))
    if tries <= fails:
        os._exit(1)  # a dying worker: what a node lost mid-unit looks like to Ray
    return unit
