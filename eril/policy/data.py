"""Policy batches, built from the inputs a policy's configuration declares.

Behaviour cloning and fine-tuning take one sample per expert key action of a successful demo
(counterfactual rows, executed only to label work, are never imitated), and behaviour cloning
optionally the recovery rows of the same demos; rollouts build the same batch from one
environment observation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch

from eril.errors import ErilError
from eril.policy.base import PolicyConfig


def expert_rows(rows: pd.DataFrame) -> pd.DataFrame:
    """The key actions to imitate: those of successful demos, never counterfactual executions."""
    keep = rows["episode_success"].astype(bool)
    if "counterfactual" in rows.columns:
        keep &= ~rows["counterfactual"].astype(bool)
    return rows[keep]


def with_recovery(rows: pd.DataFrame, dataset: str | Path | None, task: str) -> pd.DataFrame:
    """``rows`` (one task's expert key actions) and the dataset's recovery rows of the same demos
    (eril.data.counterfactuals): the expert's next key action from states a perturbed one reached.

    If ``rows`` carry point clouds (:func:`attach_clouds` first), each recovery row gets its own,
    fused in the state it reached: never its demo row's, which shows another state."""
    from eril.data.dataset import load_recovery
    from eril.data.schema import DatasetError
    from eril.sim.point_cloud import decode_cloud

    if dataset is None:
        raise ErilError("imitating recovery rows needs the dataset they are in")
    try:
        extra = load_recovery(dataset, [task])
    except DatasetError as exc:
        raise ErilError(
            f"{exc}. Recovery rows come from `eril collect --counterfactuals K --recovery`; "
            "collect the dataset so, or train without --recovery"
        ) from None
    extra = extra[extra["episode"].isin(rows["episode"].unique())].assign(
        episode_success=True, counterfactual=False, recovery=True
    )
    rows = rows.assign(recovery=False)  # BCConfig.recovery_fraction draws from the recovery rows
    if CLOUD_COLUMN in rows.columns:
        if extra["points"].isna().any():
            raise ErilError(
                f"{dataset}: the recovery rows of {task} do not all hold a point cloud, and the policy reads "
                "them; collect with `eril collect --point-cloud N --counterfactuals K --recovery`"
            )
        sizes = set(extra["n_points"].astype(int))
        demo = {len(decode_cloud(rows[CLOUD_COLUMN].iloc[0]))} if len(rows) else sizes
        if len(extra) and sizes != demo:
            raise ErilError(
                f"{dataset}: the recovery rows of {task} hold clouds of {sorted(sizes)} points, its demo rows "
                f"{sorted(demo)}: collect both with one `--point-cloud N`"
            )
        extra = extra.rename(columns={"points": CLOUD_COLUMN})
    return pd.concat([rows, extra], ignore_index=True, join="inner")


def _stack(rows: pd.DataFrame, column: str) -> np.ndarray:
    return np.stack(rows[column].to_numpy()) if len(rows) else np.zeros((0, 0))


def policy_batch(rows: pd.DataFrame, config: PolicyConfig | None = None, images: pd.DataFrame | None = None):
    """Observation at the start of key action k and the expert action a*_k, as tensors.

    ``config``: only the inputs it declares (all state inputs if None); cameras need
    ``images``, the dataset's images table (``eril collect --cameras``).
    """
    inputs = config.inputs if config is not None else ["robot_state", "task_state", "variation", "k"]
    batch: dict[str, torch.Tensor] = {"action": torch.tensor(_stack(rows, "action"), dtype=torch.float32)}
    # robot_state is always there: the energy regulariser feeds it to the predictor.
    batch["robot_state"] = torch.tensor(_stack(rows, "observation.state"), dtype=torch.float32)
    if "task_state" in inputs:
        batch["task_state"] = torch.tensor(_stack(rows, "observation.task_state"), dtype=torch.float32)
    # variation and k are always there too: the predictor takes k, the policy's hold rule variation.
    batch["variation"] = torch.tensor(rows["variation"].to_numpy(), dtype=torch.long)
    batch["k"] = torch.tensor(rows["k"].to_numpy(), dtype=torch.long)
    if config is not None and config.cameras:
        batch.update(_camera_batch(rows, config.cameras, images))
    if config is not None and config.point_cloud_points:
        batch["point_cloud"] = _cloud_batch(rows, config.point_cloud_points)
    return batch


CLOUD_COLUMN = "observation.point_cloud"


def attach_clouds(rows: pd.DataFrame, dataset, config: PolicyConfig) -> pd.DataFrame:
    """``rows`` with the dataset's point cloud of each key action (column ``observation.point_cloud``)
    when ``config`` reads clouds; unchanged otherwise."""
    if not config.point_cloud_points or CLOUD_COLUMN in rows.columns:
        return rows
    from eril.data.dataset import load_clouds
    from eril.data.schema import read_info
    from eril.sim.point_cloud import CLOUD_LAYOUT

    info_path = f"{dataset}/clouds"
    layout = read_info(dataset).get("collection", {}).get("cloud_layout", 1)
    if layout != CLOUD_LAYOUT:
        raise ErilError(
            f"{dataset} holds clouds of layout {layout}, and rollouts fuse layout {CLOUD_LAYOUT} "
            f"(eril.sim.point_cloud.CLOUD_LAYOUT): a policy trained on them would roll out on other inputs; "
            f"collect again with `eril collect --point-cloud {config.point_cloud_points}`"
        )
    try:
        clouds = load_clouds(dataset, sorted(rows["task"].unique()))
    except ErilError as exc:
        raise ErilError(
            f"the policy reads a {config.point_cloud_points}-point cloud and {info_path} cannot give it ({exc}); "
            f"collect with `eril collect --point-cloud {config.point_cloud_points}`"
        ) from None
    clouds = clouds.rename(columns={"points": CLOUD_COLUMN})[["task", "episode", "k", "n_points", CLOUD_COLUMN]]
    # Counterfactual rows share their expert row's state, hence its cloud: many rows to one cloud.
    merged = rows.merge(clouds, on=["task", "episode", "k"], how="left", validate="many_to_one")
    merged.index = rows.index  # a left merge keeps the order; keep the labels too
    expert = merged["episode_success"].astype(bool)
    missing = expert & merged[CLOUD_COLUMN].isna()
    if missing.any():
        first = merged[missing].iloc[0]
        raise ErilError(
            f"{info_path} has no cloud for {first['task']} episode {first['episode']} key action {first['k']}: "
            "the dataset was collected without --point-cloud, or its clouds are incomplete"
        )
    sizes = set(merged.loc[expert, "n_points"].astype(int))
    if sizes != {config.point_cloud_points}:
        raise ErilError(
            f"{info_path} holds clouds of {sorted(sizes)} points, the policy reads {config.point_cloud_points}: "
            f"collect with `eril collect --point-cloud {config.point_cloud_points}` or set the policy's "
            "point_cloud_points to match"
        )
    return merged.drop(columns=["n_points"])


def _cloud_batch(rows: pd.DataFrame, n_points: int) -> torch.Tensor:
    from eril.sim.point_cloud import decode_cloud

    if CLOUD_COLUMN not in rows.columns:
        raise ErilError("the policy reads point clouds: load the key actions with attach_clouds(rows, dataset, config)")
    if not len(rows):
        return torch.zeros((0, n_points, 6))
    return torch.tensor(np.stack([decode_cloud(b) for b in rows[CLOUD_COLUMN]]))


def _camera_batch(rows: pd.DataFrame, cameras: list[str], images: pd.DataFrame | None) -> dict[str, torch.Tensor]:
    from eril.data.dataset import decode_png

    if images is None:
        raise ErilError(
            f"the policy reads cameras {cameras}: collect the dataset with `eril collect --cameras "
            f"{','.join(cameras)}` and pass its images"
        )
    index = images.set_index(["task", "episode", "k", "camera"])
    out: dict[str, list] = {}
    for cam in cameras:
        rgb, depth = [], []
        for task, episode, k in zip(rows["task"], rows["episode"], rows["k"], strict=True):
            key = (task, episode, k, cam)
            if key not in index.index:
                raise ErilError(f"no {cam} image for {task} episode {episode} key action {k} in the dataset")
            record = index.loc[key]
            rgb.append(decode_png(record["rgb_png"]))
            depth.append(decode_png(record["depth_mm_png"]).astype(np.float32) / 1000.0)
        out[f"{cam}_rgb"] = torch.tensor(np.stack(rgb))
        out[f"{cam}_depth"] = torch.tensor(np.stack(depth))
    return out


def observation_batch(observation: dict[str, np.ndarray], variation: int, k: int, config: PolicyConfig):
    """A batch of one from an environment observation (:class:`eril.tasks.env.TaskEnv`)."""
    batch = {
        "robot_state": torch.as_tensor(observation["robot_state"], dtype=torch.float32)[None],
        "variation": torch.tensor([variation]),
        "k": torch.tensor([k]),
    }
    if "task_state" in config.inputs:
        batch["task_state"] = torch.as_tensor(observation["task_state"], dtype=torch.float32)[None]
    for cam in config.cameras:
        for kind in ("rgb", "depth"):
            name = f"{cam}_{kind}"
            if name not in observation:
                raise ErilError(f"the policy reads camera {cam!r}: build the environment with cameras={config.cameras}")
            batch[name] = torch.as_tensor(observation[name])[None]
    if config.point_cloud_points:
        if "point_cloud" not in observation:
            raise ErilError(
                f"the policy reads a point cloud: build the environment with point_cloud={config.point_cloud_points}"
            )
        batch["point_cloud"] = torch.as_tensor(observation["point_cloud"], dtype=torch.float32)[None]
    return batch


def index_batch(batch: dict[str, torch.Tensor], idx: torch.Tensor) -> dict[str, torch.Tensor]:
    return {name: value[idx] for name, value in batch.items()}
