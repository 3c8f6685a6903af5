"""``eril probe-predictor``: does the predictor know how work depends on the action?

Measured on the predictor's held-out (test) episodes of a dataset collected with
``--counterfactuals K`` (every state there comes with the expert action executed as a policy's
action is, the *reference*, and K perturbed actions, all executed from the restored snapshot):

- MAE on the expert rows and on the perturbed rows by perturbation size (position 1 / 2 / 5 cm,
  rotation 5 / 10 / 15 deg);
- pairwise ranking accuracy: over pairs of actions executed from the same state whose measured
  work differs by more than ``tie_J``, how often the predictor orders them as measured;
- along the gradient: from each probed state the reference action is moved a step against the
  predicted work's gradient (2 cm of position and 10 deg of rotation, in the gradient's
  direction) and along ``random_directions`` random directions of the same size; each is
  executed in the simulator from the snapshot, and the predicted change is correlated with the
  measured one (Pearson r over the states), and the share of gradient steps that lowered the
  measured work is reported.

The simulator part reruns the held-out demos (collection is deterministic: the same seed
gives the same demo) with snapshots before every key action.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from eril import measures
from eril.errors import ErilError
from eril.geometry import quat_multiply
from eril.predictor.model import EnergyPredictor
from eril.predictor.train import PredictorConfig, split_episodes

POSITION_STEP_M = 0.02
ROTATION_STEP_RAD = math.radians(10.0)


@dataclass
class ProbeConfig:
    tie_J: float = 0.5  # pairs closer than this in measured work are ties, not ranked
    states: int = 40  # held-out states executed along gradient / random directions, per task
    random_directions: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.states < 0 or self.random_directions < 0 or not self.tie_J >= 0:
            raise ErilError("probe: states and random_directions must be >= 0 and tie_J >= 0")


def _rotvec_quat_xyzw(r: torch.Tensor) -> torch.Tensor:
    angle = r.norm(dim=-1, keepdim=True)
    axis = r / angle.clamp_min(1e-12)
    return torch.cat([axis * torch.sin(angle / 2), torch.cos(angle / 2)], dim=-1)


def step_action(action: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
    """Move 9-D actions by 6-D unit directions: 2 cm of position and 10 deg of rotation at full length."""
    position = action[..., 0:3] + POSITION_STEP_M * direction[..., 0:3]
    rotation = quat_multiply(_rotvec_quat_xyzw(ROTATION_STEP_RAD * direction[..., 3:6]), action[..., 3:7])
    return torch.cat([position, rotation, action[..., 7:9]], dim=-1)


def descent_direction(model: EnergyPredictor, state: torch.Tensor, action: torch.Tensor, k: torch.Tensor):
    """Unit 6-D directions (position in 2 cm, rotation in 10 deg units) of steepest predicted descent."""
    u = torch.zeros(action.shape[0], 6, requires_grad=True)
    model(state, step_action(action, u), k).sum().backward()
    g = -u.grad
    return g / g.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _predict(model: EnergyPredictor, rows: pd.DataFrame) -> np.ndarray:
    state = torch.tensor(np.stack(rows["observation.state"].to_numpy()), dtype=torch.float32)
    action = torch.tensor(np.stack(rows["action"].to_numpy()), dtype=torch.float32)
    k = torch.tensor(rows["k"].to_numpy(), dtype=torch.float32)
    with torch.no_grad():
        return model(state, action, k).numpy()


def ranking_accuracy(
    rows: pd.DataFrame, predicted: np.ndarray, tie_J: float, label: str = "action_work"
) -> tuple[float, int]:
    """Share of same-state action pairs (measured |dE| > tie_J, E the ``label`` column) that the
    prediction orders right."""
    rows = rows.assign(_pred=predicted)
    right = total = 0
    for _, group in rows.groupby(["episode", "k"]):
        work, pred = group[label].to_numpy(), group["_pred"].to_numpy()
        i, j = np.triu_indices(len(work), 1)
        sel = np.abs(work[i] - work[j]) > tie_J
        right += int((np.sign(work[i] - work[j]) == np.sign(pred[i] - pred[j]))[sel].sum())
        total += int(sel.sum())
    return (right / total if total else float("nan")), total


def _size_label(perturbation: np.ndarray) -> str:
    position_cm = 100 * np.linalg.norm(perturbation[0:3])
    rotation_deg = math.degrees(np.linalg.norm(perturbation[3:6]))
    parts = []
    if position_cm > 0.05:
        parts.append(f"{position_cm:.0f} cm")
    if rotation_deg > 0.05:
        parts.append(f"{rotation_deg:.0f} deg")
    return " + ".join(parts) or "flags only"


def held_out_rows(frame: pd.DataFrame, task: str, config: PredictorConfig) -> pd.DataFrame:
    """The rows of the predictor's test episodes of ``task`` with a finite label (its measure)."""
    label = measures.require_column(frame, config.measure)
    rows = frame[(frame["task"] == task) & frame["episode_success"].astype(bool)]
    split = split_episodes(rows["episode"].to_numpy(), config, task)
    rows = rows[rows["episode"].isin(split.test)]
    return rows[np.isfinite(rows[label].to_numpy(dtype=np.float64))]


def dataset_metrics(model: EnergyPredictor, rows: pd.DataFrame, tie_J: float, label: str = "action_work") -> dict:
    """MAE by row kind and perturbation size, and ranking accuracy, on held-out rows (``label``: the
    column the predictor learned)."""
    if "counterfactual" not in rows.columns or not rows["counterfactual"].any():
        raise ErilError(
            "the dataset has no counterfactual rows: collect it with `eril collect --counterfactuals K` to probe"
        )
    predicted = _predict(model, rows)
    error = np.abs(predicted - rows[label].to_numpy())
    cf = rows["counterfactual"].to_numpy(dtype=bool)
    perturbation = np.stack(rows["perturbation"].to_numpy())
    reference = cf & (np.abs(perturbation).sum(axis=1) == 0)
    out = {"mae_expert_J": float(error[~cf].mean()) if (~cf).any() else float("nan")}
    out["mae_reference_J"] = float(error[reference].mean()) if reference.any() else float("nan")
    perturbed = cf & ~reference
    labels = np.array([_size_label(p) for p in perturbation])
    out["mae_by_size_J"] = {
        label: float(error[perturbed & (labels == label)].mean()) for label in sorted(set(labels[perturbed]))
    }
    near = perturbed & np.array([lbl in ("2 cm", "10 deg", "2 cm + 10 deg") for lbl in labels])
    out["mae_2cm_10deg_J"] = float(error[near].mean()) if near.any() else float("nan")
    executed_alike = rows[cf]  # reference + perturbed: executed the same way from the same snapshot
    out["ranking_accuracy"], out["ranked_pairs"] = ranking_accuracy(executed_alike, predicted[cf], tie_J, label)
    return out


def gradient_metrics(
    model: EnergyPredictor,
    task: str,
    rows: pd.DataFrame,
    config: ProbeConfig,
    measure: str = measures.DEFAULT_MEASURE,
    params: object = None,
) -> dict:
    """Execute gradient and random steps from held-out demo states in the simulator (see the module doc).

    Each execution is measured with ``measure`` (constants ``params``), the predictor's label."""
    meter = measures.get(measure)
    from eril.data.counterfactuals import SnapshotRecorder
    from eril.sim import snapshot
    from eril.tasks.demo import DemoRunner

    runner = DemoRunner(task)
    sim = runner.sim
    rng = np.random.default_rng([config.seed, 7])
    expert = rows[~rows["counterfactual"].astype(bool)] if "counterfactual" in rows.columns else rows
    episodes = expert.drop_duplicates("episode")[["episode", "seed", "variation"]].to_numpy()
    rng.shuffle(episodes)
    predicted_grad, measured_grad, predicted_rand, measured_rand = [], [], [], []
    for _episode, seed, variation in episodes:
        if len(measured_grad) >= config.states:
            break
        recorder = SnapshotRecorder(runner)
        record = runner.run(int(variation), int(seed), on_attempt=recorder.on_attempt,
                            before_action=recorder.before_action)  # fmt: skip
        if not record.success:
            continue
        for ka in record.key_actions:
            if len(measured_grad) >= config.states:
                break
            state = torch.tensor(ka.robot_state, dtype=torch.float32)[None]
            action = torch.tensor(ka.action, dtype=torch.float32)[None]
            k = torch.tensor([float(ka.k)])
            directions = [descent_direction(model, state, action, k)]
            for _ in range(config.random_directions):
                d = torch.tensor(rng.normal(size=(1, 6)), dtype=torch.float32)
                directions.append(d / d.norm())
            candidates = [action] + [step_action(action, d).detach() for d in directions]
            with torch.no_grad():
                predicted = [float(model(state, a, k)) for a in candidates]
            measured = []
            for a in candidates:
                snapshot.restore(sim, recorder.snapshots[ka.k], runner.task)
                try:
                    result = sim.execute(a[0].double().numpy(), should_stop=lambda: runner.task.success(sim))
                    measured.append(meter(result.trace, params))
                except ErilError:  # IK, planning, timing, physics: the step cannot be executed
                    measured.append(float("nan"))
            if not all(np.isfinite(measured)):
                continue
            predicted_grad.append(predicted[1] - predicted[0])
            measured_grad.append(measured[1] - measured[0])
            for i in range(2, len(candidates)):
                predicted_rand.append(predicted[i] - predicted[0])
                measured_rand.append(measured[i] - measured[0])

    def corr(a: list[float], b: list[float]) -> float:
        if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
            return float("nan")
        return float(np.corrcoef(a, b)[0, 1])

    return {
        "states": len(measured_grad),
        "r_gradient": corr(predicted_grad, measured_grad),
        "r_random": corr(predicted_rand, measured_rand),
        "gradient_lowers_work": float(np.mean(np.array(measured_grad) < 0)) if measured_grad else float("nan"),
        "mean_measured_change_gradient_J": float(np.mean(measured_grad)) if measured_grad else float("nan"),
        "mean_measured_change_random_J": float(np.mean(measured_rand)) if measured_rand else float("nan"),
    }


def probe_task(
    model: EnergyPredictor, meta: dict, frame: pd.DataFrame, task: str, config: ProbeConfig, params: object = None
) -> dict:
    """Every probe figure of one task's predictor (its checkpoint's config.json is ``meta``), on the
    measure it predicts (constants ``params``, those the dataset was labelled with)."""
    train_config = PredictorConfig(**meta["train"]) if isinstance(meta.get("train"), dict) else PredictorConfig()
    rows = held_out_rows(frame, task, train_config)
    out = dataset_metrics(model, rows, config.tie_J, measures.get(train_config.measure).column)
    if config.states > 0:
        out.update(gradient_metrics(model, task, rows, config, train_config.measure, params))
    return out


def probe_table(results: dict[str, dict]) -> str:
    """Markdown: one row per task."""
    # ratio: the 2 cm / 10 deg MAE over the reference rows' (the expert action executed from the
    # same restored states as the perturbed ones, like for like); the demo rows' MAE beside it.
    header = (
        "| task | MAE expert [J] | MAE reference [J] | MAE 2 cm / 10 deg [J] | ratio to reference | ranking acc. "
        "| pairs | r(gradient) | r(random) | gradient lowers work | states |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for task, m in results.items():
        ratio = m["mae_2cm_10deg_J"] / m["mae_reference_J"] if m.get("mae_reference_J") else float("nan")
        lines.append(
            f"| {task} | {m['mae_expert_J']:.2f} | {m.get('mae_reference_J', float('nan')):.2f} | "
            f"{m['mae_2cm_10deg_J']:.2f} | {ratio:.2f} | "
            f"{100 * m['ranking_accuracy']:.1f} % | {m['ranked_pairs']} | {m.get('r_gradient', float('nan')):.2f} | "
            f"{m.get('r_random', float('nan')):.2f} | {100 * m.get('gradient_lowers_work', float('nan')):.0f} % | "
            f"{m.get('states', 0)} |"
        )
    sizes = sorted({s for m in results.values() for s in m["mae_by_size_J"]})
    detail = "\n\nMAE [J] by perturbation size (held-out states):\n\n| task | " + " | ".join(sizes) + " |\n|---|"
    detail += "---:|" * len(sizes) + "\n"
    for task, m in results.items():
        detail += f"| {task} | " + " | ".join(f"{m['mae_by_size_J'].get(s, float('nan')):.2f}" for s in sizes) + " |\n"
    return header + "\n".join(lines) + detail


def probe_predictors(
    predictor_dir: str | Path, dataset: str | Path, tasks: list[str] | None, config: ProbeConfig
) -> tuple[str, dict]:
    """Probe ``predictor_dir/<task>`` for each task on ``dataset``; writes ``probe.md`` beside them."""
    import json

    from eril.data.dataset import load_key_actions
    from eril.data.schema import read_info
    from eril.predictor.checkpoint import load_predictor

    predictor_dir = Path(predictor_dir)
    frame = load_key_actions(dataset, tasks)
    params = measures.dataset_params(read_info(dataset))
    tasks = tasks or sorted(frame["task"].unique())
    results = {}
    for task in tasks:
        model, meta = load_predictor(predictor_dir / task, task=task)
        measure = (meta.get("train") or {}).get("measure", measures.DEFAULT_MEASURE)
        results[task] = probe_task(model, meta, frame, task, config, params.get(measure))
    table = probe_table(results)
    (predictor_dir / "probe.md").write_text(table)
    (predictor_dir / "probe.json").write_text(json.dumps(results, indent=1))
    return table, results
