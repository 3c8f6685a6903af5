"""Pictures of tasks: demo videos and contact sheets (what a user looks at to trust a scene)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eril.sim.cameras import CameraRig
from eril.tasks.demo import DemoRecord, DemoRunner


def record_demo_video(
    runner: DemoRunner,
    variation: int,
    seed: int,
    path: str | Path,
    camera: str = "front",
    size: int = 256,
    fps: int = 20,
) -> DemoRecord:
    """Run a demo while rendering ``camera`` at every control tick; write an MP4 (or GIF) to ``path``."""
    import imageio.v2 as imageio

    frames: list[np.ndarray] = []
    with CameraRig(runner.sim.model, size=size) as rig:

        def grab() -> None:
            frames.append(rig.render(runner.sim.data, camera).rgb)

        def restart(_attempt: int) -> None:
            frames.clear()  # keep only the attempt that the record describes

        runner.sim.on_tick = grab
        try:
            record = runner.run(variation, seed, on_attempt=restart)
        finally:
            runner.sim.on_tick = None
        frames.append(rig.render(runner.sim.data, camera).rgb)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps)
    else:
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    return record


def contact_sheet(
    task_names: list[str],
    path: str | Path,
    seed: int = 0,
    camera: str = "front",
    size: int = 192,
    after_demo: bool = True,
) -> list[DemoRecord | None]:
    """A PNG grid: for every task, the scene at reset and (optionally) after its scripted demo."""
    import imageio.v2 as imageio
    from PIL import Image, ImageDraw

    tiles = []
    records: list[DemoRecord | None] = []
    for name in task_names:
        runner = DemoRunner(name)
        variation = (seed * 7919) % runner.task.num_variations
        record = runner.run(variation, seed) if after_demo else None
        runner.reset(variation, record.attempt_seed if record else seed)
        with CameraRig(runner.sim.model, size=size) as rig:
            row = [rig.render(runner.sim.data, camera).rgb]
            if record is not None:
                replay = DemoRecord(name, variation, seed, record.attempt_seed, 1, False)
                runner.execute_waypoints(replay)
                row.append(rig.render(runner.sim.data, camera).rgb)
        label = f"{name} v{variation}" + (
            f"  {'ok' if record.success else 'FAILED'} {record.work:.0f} J" if record else ""
        )
        tile = Image.fromarray(np.concatenate(row, axis=1))
        ImageDraw.Draw(tile).text((4, 4), label, fill=(255, 255, 255))
        tiles.append(np.asarray(tile))
        records.append(record)
    columns = 2 if len(tiles) > 3 else 1
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.concatenate(
        [np.concatenate(tiles[r * columns : (r + 1) * columns], axis=1) for r in range(len(tiles) // columns)], axis=0
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, grid)
    return records
