"""Energy measures of a key action: functions of its per-step trace, in one registry.

A measure maps the trace of one executed key action (:class:`eril.sim.tracking.StepTrace`:
``tau`` (T, 7) motor torque [Nm], ``q`` (T + 1, 7) joint angles [rad], ``qd`` (T, 7) joint
velocities [rad/s], ``contact`` (T,) whether the robot touches its surroundings, ``dt`` the
physics step [s]) to one number. ``eril collect`` labels every registered measure in one pass,
one dataset column ``action_<name>`` each (the paper's work proxy keeps its column name
``action_work``); ``--measure NAME`` picks the label that the filter, the predictor and
fine-tuning use (default: ``work``, the paper's).

The measures (all in J):

- ``work``: the paper's proxy sum_t sum_j |tau_tj| |dq_tj| (Eqs. 1-3, :mod:`eril.work`);
  dq_t = q_t - q_(t-1), the joint displacement of physics step t.
- ``positive_work``: sum_t sum_j max(tau_tj dq_tj, 0), the mechanical work the motors put in:
  a drive that can regenerate does not pay for negative (braking) work. Per joint: braking
  energy of one joint is not credited to another (no shared-bus accounting).
- ``friction_loss``: sum_t sum_j tau_f,j(qd_tj) qd_tj dt, the energy that the identified joint
  friction of the real Panda (Gaz et al. 2019) would dissipate along the executed motion. The
  simulator does not apply this friction (its joints have MuJoCo damping); this is an estimate
  of a cost the metered torque does not contain. tau_f(v) v >= 0 for every v.
- ``copper_loss``: sum_t sum_j R_j / k_j^2 tau_tj^2 dt, the resistive loss in the motor
  windings when joint j delivers torque tau_tj: I = tau / k (k the torque constant referred to
  the joint side, gear ratio included). No public torque constants or winding resistances of
  the Panda's motors exist: the constants are ASSUMPTIONS (:class:`CopperLossModel`, recorded
  in each dataset's info.json), configurable per collection (``eril collect --measure-params``).
  Only the ratios between actions and policies mean something, not the Joules.
- ``work_free_space`` / ``work_contact``: the paper's work over the steps where the robot is
  free / in contact: in contact when the arm, hand, fingers or a held object touch something
  that is neither the robot nor a held object (a button, an object being grasped, the table), or
  when the hand holds part of a mechanism (a drawer, a tap handle: a graspable body without a
  free joint). Carrying a loose object through the air is free space. Their sum is ``work``.
  Contacts are sampled every ``SimConfig.collision_check_every`` physics steps (10 ms) and hold
  until the next sample.

Adding a measure is one decorated function here::

    @measure("peak_power", unit="W", description="largest total joint power")
    def peak_power(trace) -> float:
        return float(np.max(np.sum(trace.tau * trace.qd, axis=1), initial=0.0))

A measure with parameters declares them as a frozen dataclass (``params=...``): the function
receives them as its second argument, ``--measure-params`` overrides them, and info.json
records the values each dataset was labelled with.

numpy only: learning code imports this module (through :mod:`eril.data.schema`) and must not
pay for MuJoCo or torch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from eril.errors import ConfigError
from eril.work import step_work

if TYPE_CHECKING:
    import pandas as pd

    from eril.sim.tracking import StepTrace

DEFAULT_MEASURE = "work"  # the paper's work proxy


@dataclass(frozen=True)
class Measure:
    """One registered measure: its function, unit, one-line description and parameters."""

    name: str
    fn: Callable[..., float]
    unit: str
    description: str
    params: Any = None  # a frozen dataclass of the measure's constants, or None

    @property
    def column(self) -> str:
        """The dataset column of its per-key-action value."""
        return column(self.name)

    def __call__(self, trace: StepTrace, params: Any = None) -> float:
        """The measure of one key action's trace; ``params`` replaces the registered constants."""
        if self.params is None:
            return float(self.fn(trace))
        return float(self.fn(trace, self.params if params is None else params))


MEASURES: dict[str, Measure] = {}


def measure(name: str, unit: str, description: str, params: Any = None) -> Callable:
    """Register ``fn(trace[, params]) -> float`` as the measure ``name`` (a decorator)."""

    def register(fn: Callable[..., float]) -> Callable[..., float]:
        if name in MEASURES:
            raise ValueError(f"measure {name!r} is registered twice")
        MEASURES[name] = Measure(name, fn, unit, description, params)
        return fn

    return register


def column(name: str) -> str:
    """Dataset column of measure ``name``: ``action_<name>`` (``action_work`` for the paper's)."""
    return f"action_{name}"


def get(name: str) -> Measure:
    """The registered measure ``name``; ConfigError listing the measures if there is none."""
    try:
        return MEASURES[name]
    except KeyError:
        raise ConfigError(f"unknown measure {name!r}; the measures are: {', '.join(MEASURES)}") from None


def names() -> list[str]:
    """The registered measures' names, the paper's first."""
    return list(MEASURES)


# ------------------------------------------------------------------ the measures
def _dq(trace: StepTrace) -> np.ndarray:
    return np.diff(np.asarray(trace.q, dtype=np.float64), axis=0)


def _contact(trace: StepTrace) -> np.ndarray:
    contact = getattr(trace, "contact", None)
    n = len(trace.tau)
    if contact is None or len(contact) != n:
        raise ValueError(f"the trace has no per-step contact flags for its {n} steps: record them with the Tracker")
    return np.asarray(contact, dtype=bool)


@measure("work", "J", "joint-space work proxy sum |tau| |dq| (the paper's Eqs. 1-3)")
def work(trace: StepTrace) -> float:
    return float(step_work(trace.tau, trace.q).sum())


@measure("positive_work", "J", "positive mechanical work sum max(tau dq, 0) per joint (regeneration)")
def positive_work(trace: StepTrace) -> float:
    return float(np.maximum(np.asarray(trace.tau, dtype=np.float64) * _dq(trace), 0.0).sum())


@dataclass(frozen=True)
class FrictionModel:
    """Panda joint friction tau_f(v) = phi1 / (1 + exp(-phi2 (v + phi3))) - phi1 / (1 + exp(-phi2 phi3)).

    Identified by Gaz et al. 2019 (the MATLAB model accompanying the paper, ``get_FrictionTorque.m``),
    per joint 1..7: phi1 [Nm], phi2 [s/rad], phi3 [rad/s]. tau_f(0) = 0.
    """

    phi1: tuple[float, ...] = (0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489)
    phi2: tuple[float, ...] = (5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336)
    phi3: tuple[float, ...] = (0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526)

    def torque(self, qd: np.ndarray) -> np.ndarray:
        """Friction torque [Nm] at joint velocities ``qd`` (..., 7) [rad/s]."""
        p1, p2, p3 = (np.asarray(v, dtype=np.float64) for v in (self.phi1, self.phi2, self.phi3))
        return p1 / (1.0 + np.exp(-p2 * (qd + p3))) - p1 / (1.0 + np.exp(-p2 * p3))


@measure(
    "friction_loss",
    "J",
    "energy the identified Panda joint friction (Gaz et al. 2019) dissipates: sum tau_f(qd) qd dt",
    params=FrictionModel(),
)
def friction_loss(trace: StepTrace, model: FrictionModel) -> float:
    qd = np.asarray(trace.qd, dtype=np.float64)
    return float((model.torque(qd) * qd).sum() * trace.dt)


@dataclass(frozen=True)
class CopperLossModel:
    """ASSUMED motor constants, referred to the joint side, per joint 1..7.

    No public torque constants or winding resistances of the Panda's motors exist. These values
    are an assumption of the size of a cobot's joint drive (a frameless motor behind a ~100:1
    harmonic drive: about 10 A for the 87 Nm joints 1-4 at their limit, about 3 A for the 12 Nm
    joints 5-7), not a measurement: use the copper loss to compare actions and policies, not as
    Joules a real Panda draws. Change them with ``eril collect --measure-params``.

    resistance_ohm: winding (phase-to-phase) resistance R [Ohm]; torque_constant_Nm_per_A: joint
    torque per motor current k [Nm/A] (motor torque constant x gear ratio x gear efficiency).
    """

    resistance_ohm: tuple[float, ...] = (0.5, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0)
    torque_constant_Nm_per_A: tuple[float, ...] = (9.0, 9.0, 9.0, 9.0, 4.0, 4.0, 4.0)

    def __post_init__(self) -> None:
        if min(self.resistance_ohm) < 0 or min(self.torque_constant_Nm_per_A) <= 0:
            raise ConfigError(f"copper-loss constants: resistances must be >= 0 and torque constants > 0, got {self}")


@measure(
    "copper_loss",
    "J",
    "resistive winding loss sum R / k^2 tau^2 dt with ASSUMED motor constants (none are public for the Panda)",
    params=CopperLossModel(),
)
def copper_loss(trace: StepTrace, motors: CopperLossModel) -> float:
    r = np.asarray(motors.resistance_ohm, dtype=np.float64)
    k = np.asarray(motors.torque_constant_Nm_per_A, dtype=np.float64)
    tau = np.asarray(trace.tau, dtype=np.float64)
    return float((r / k**2 * tau**2).sum() * trace.dt)


@measure("work_free_space", "J", "the paper's work over the steps where the robot touches nothing")
def work_free_space(trace: StepTrace) -> float:
    return float(step_work(trace.tau, trace.q)[~_contact(trace)].sum())


@measure("work_contact", "J", "the paper's work over the steps where the robot touches its surroundings")
def work_contact(trace: StepTrace) -> float:
    return float(step_work(trace.tau, trace.q)[_contact(trace)].sum())


# ------------------------------------------------------------------ collection and learning
def parse_params(overrides: dict[str, dict] | None) -> dict[str, Any]:
    """Measure constants from a JSON-like ``{measure: {field: value}}`` (``--measure-params``).

    Returns ``{measure: params dataclass}`` for the measures named; ConfigError for an unknown
    measure, a measure without constants or an unknown or ill-sized field.
    """
    out: dict[str, Any] = {}
    for name, values in (overrides or {}).items():
        entry = get(name)
        if entry.params is None:
            raise ConfigError(f"measure {name!r} has no constants to set")
        if not isinstance(values, dict):
            raise ConfigError(f"--measure-params {name}: expected an object of constants, got {values!r}")
        known = {f.name for f in fields(entry.params)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(
                f"--measure-params {name}: unknown constants {unknown}; its constants are {sorted(known)}"
            )
        converted = {}
        for key, value in values.items():
            default = getattr(entry.params, key)
            array = np.asarray(value, dtype=np.float64)
            if array.shape != np.shape(default) or not np.isfinite(array).all():
                raise ConfigError(
                    f"--measure-params {name}.{key}: expected {len(default)} finite numbers, got {value!r}"
                )
            converted[key] = tuple(float(v) for v in array)
        out[name] = replace(entry.params, **converted)  # the constants' own checks run here
    return out


def label(trace: StepTrace, params: dict[str, Any] | None = None) -> dict[str, float]:
    """Every registered measure of one key action's trace, by column name (one pass)."""
    params = params or {}
    return {m.column: m(trace, params.get(m.name)) for m in MEASURES.values()}


def invalid_labels() -> dict[str, float]:
    """The labels of an action that could not be executed: NaN for every measure."""
    return {m.column: float("nan") for m in MEASURES.values()}


def describe(params: dict[str, Any] | None = None) -> dict[str, dict]:
    """What info.json records about each measure: column, unit, description, constants used."""
    params = params or {}
    out = {}
    for m in MEASURES.values():
        entry: dict[str, Any] = {"column": m.column, "unit": m.unit, "description": m.description}
        used = params.get(m.name, m.params)
        if used is not None:
            entry["params"] = asdict(used)
        out[m.name] = entry
    return out


def require_column(frame: pd.DataFrame, name: str, where: object = "the dataset") -> str:
    """The column of measure ``name`` in a key-action frame, checked to label every row.

    ConfigError for an unknown measure; DatasetError when the dataset was collected before the
    measure existed (no column, or shards without it: a collection resumed by a newer eril).
    """
    from eril.data.schema import DatasetError

    col = get(name).column
    if col not in frame.columns:
        raise DatasetError(
            f"{where} has no {col!r} column: it was collected before eril labelled the measure {name!r}; "
            f"re-collect it with this eril (`eril collect`) to use --measure {name}"
        )
    values = frame[col].to_numpy(dtype=np.float64, na_value=np.nan)
    if "action_work" in frame.columns:  # invalid counterfactual actions are NaN in every measure
        unlabelled = np.isnan(values) & np.isfinite(frame["action_work"].to_numpy(dtype=np.float64))
    else:
        unlabelled = np.isnan(values)
    if unlabelled.any():
        raise DatasetError(
            f"{where}: {int(unlabelled.sum())} of {len(values)} key actions lack {col!r} (shards collected before "
            f"eril labelled the measure {name!r}); re-collect the dataset with this eril to use --measure {name}"
        )
    return col


def resume_settings(settings: dict) -> dict:
    """A config's settings for a resume key: ``measure`` left out when it is the paper's, so that
    checkpoints made before measures existed still resume."""
    if settings.get("measure") == DEFAULT_MEASURE:
        settings = {k: v for k, v in settings.items() if k != "measure"}
    return settings


def dataset_params(info: dict) -> dict[str, Any]:
    """The measure constants a dataset was labelled with (its info.json ``measures``), as params
    dataclasses; the registered defaults for measures it does not record."""
    out: dict[str, Any] = {}
    recorded = info.get("measures") if isinstance(info.get("measures"), dict) else {}
    for name, entry in recorded.items():
        m = MEASURES.get(name)
        if m is not None and m.params is not None and isinstance(entry, dict) and isinstance(entry.get("params"), dict):
            values = {k: tuple(v) if isinstance(v, list) else v for k, v in entry["params"].items()}
            out[name] = replace(m.params, **values)
    return out
