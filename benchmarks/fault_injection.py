"""Fault injection: random SIGKILLs of ``eril collect`` and ``eril evaluate``, each followed by a
resume; counts lost and duplicated episodes (target 0 / 0) and checks the results are identical
to an uninterrupted run.

    python benchmarks/fault_injection.py                 # 5 kills of each, a few minutes on 2 cores
    python benchmarks/fault_injection.py --kills 10 --seed 3 --workdir /tmp/fi

What runs (all real: the CLI in subprocesses, MuJoCo, OMPL, toppra):

1. reference: ``eril collect`` (2 tasks, ``--demos`` each, small shards, 2 workers), uninterrupted;
2. the same command into another directory, SIGKILLed ``--kills`` times at random moments
   (uniform over the reference run's duration, so kills hit start-up, demos and shard writes),
   each kill followed by a rerun, then one rerun to the end;
3. a quickly trained policy (``eril train-policy``), an uninterrupted ``eril evaluate`` as the
   reference, and the same evaluation killed ``--kills`` times and resumed.

Counted from the raw files on disk (not through the loaders, which refuse duplicates): an
episode is *lost* if the reference has it and the resumed output does not, *duplicated* if two
files hold it. The resumed results must also equal the reference bit for bit (work labels,
success, evaluation work). Figures are printed, never asserted (``benchmarks/`` is not a test suite).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def eril(*args: str) -> list[str]:
    return [sys.executable, "-m", "eril.cli", *args]


def run(cmd: list[str]) -> float:
    """Run to the end (must succeed); returns wall seconds."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[2:])} failed (rc {proc.returncode}):\n{proc.stderr[-2000:]}")
    return time.perf_counter() - t0


def _finished_files(out: Path) -> int:
    return len(list(out.glob("episodes/*/*.parquet"))) + len(list(out.glob("episodes/*/*.json")))


def run_and_kill(cmd: list[str], out: Path, after_s: float | None, rng: random.Random) -> bool:
    """Start ``cmd``, SIGKILL it (its pool workers die with it); True if it was killed.

    ``after_s``: kill at that time; None: kill 0-1 s after the run has finished one more
    shard / unit file (so that the kill lands in the middle of real work, not in start-up).
    """
    before = _finished_files(out)
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.perf_counter() + (after_s if after_s is not None else 600.0)
    while proc.poll() is None and time.perf_counter() < deadline:
        if after_s is None and _finished_files(out) > before:
            deadline = min(deadline, time.perf_counter() + rng.uniform(0.0, 1.0))
            after_s = 0.0  # armed
        time.sleep(0.02)
    if proc.poll() is not None:
        return False  # finished before the kill
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return True


def kill_and_resume(cmd: list[str], out: Path, kills: int, span_s: float, rng: random.Random) -> tuple[dict, list]:
    """SIGKILL ``cmd --out <round dir>`` ``kills`` times at random moments, resuming after each.

    A run that finishes before its kill completes its round: the next kill starts a new round
    in a fresh directory, so every one of the ``kills`` lands in an unfinished job. Returns the
    figures and the round directories (each resumed to the end).
    """
    rounds = [out.with_name(f"{out.name}_0")]
    killed = finished_first = 0
    progress = []  # finished shard / unit files after each kill
    while killed < kills:
        # Every other kill at a random time of an uninterrupted run's duration (start-up, episodes,
        # writes), the others just after a shard / unit was finished (in the middle of the next).
        after = rng.uniform(0.3, 0.9 * span_s) if (killed + finished_first) % 2 == 0 else None
        if run_and_kill([*cmd, "--out", str(rounds[-1])], rounds[-1], after, rng):
            killed += 1
            progress.append(_finished_files(rounds[-1]))
        else:
            finished_first += 1
            rounds.append(out.with_name(f"{out.name}_{len(rounds)}"))
    t = run([*cmd, "--out", str(rounds[-1])])  # the last round's final resume, to the end
    figures = {"kills": killed, "rounds": len(rounds), "runs_that_finished_first": finished_first}
    figures["files_done_after_each_kill"] = progress
    return {**figures, "final_resume_s": round(t, 1)}, rounds


# ------------------------------------------------------------------ counting
def raw_collection(root: Path) -> tuple[Counter, pd.DataFrame]:
    """(task, episode) -> number of episodes files holding it; all key-action rows of all data files."""
    held: Counter = Counter()
    for path in sorted((root / "episodes").glob("*/shard-*.parquet")):
        table = pq.read_table(path, columns=["task", "episode"])
        held.update(zip(table["task"].to_pylist(), table["episode"].to_pylist(), strict=True))
    frames = [pq.read_table(p).to_pandas() for p in sorted((root / "data").glob("*/shard-*.parquet"))]
    return held, pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def raw_evaluation(root: Path) -> tuple[Counter, dict]:
    held: Counter = Counter()
    records = {}
    for path in sorted((root / "episodes").glob("*/unit-*.json")):
        for r in json.loads(path.read_text())["episodes"]:
            held[(r["task"], r["episode"])] += 1
            records[(r["task"], r["episode"])] = r
    return held, records


def compare_collections(ref: Path, outs: list[Path]) -> dict:
    ref_held, ref_rows = raw_collection(ref)
    keys = ["task", "episode", "k"]
    a = ref_rows.sort_values(keys, kind="stable").reset_index(drop=True)
    from eril.data.dataset import load_key_actions

    totals = {"episodes": 0, "lost": 0, "duplicated": 0, "duplicated_key_action_rows": 0}
    identical, loader = True, "ok"
    for out in outs:
        held, rows = raw_collection(out)
        b = rows.drop_duplicates(keys).sort_values(keys, kind="stable").reset_index(drop=True)
        identical &= len(a) == len(b) and np.array_equal(a["action_work"].to_numpy(), b["action_work"].to_numpy())
        totals["episodes"] += sum(ref_held.values())
        totals["lost"] += sum(1 for k in ref_held if held[k] == 0)
        totals["duplicated"] += sum(n - 1 for n in held.values() if n > 1)
        totals["duplicated_key_action_rows"] += int(rows.duplicated(keys).sum()) if len(rows) else 0
        try:
            load_key_actions(out)
        except Exception as exc:  # the loader's verdict on a resumed dataset, printed
            loader = f"{out.name}: {type(exc).__name__}: {exc}"
    return {**totals, "identical_work_labels": bool(identical), "loader": loader}


def compare_evaluations(ref: Path, outs: list[Path]) -> dict:
    ref_held, ref_records = raw_evaluation(ref)
    fields = ("success", "work_J", "n_key_actions", "invalid_action")
    totals = {"episodes": 0, "lost": 0, "duplicated": 0, "eval_info_episodes": 0}
    identical = True
    for out in outs:
        held, records = raw_evaluation(out)
        identical &= all(k in records and all(records[k][f] == ref_records[k][f] for f in fields) for k in ref_records)
        totals["episodes"] += sum(ref_held.values())
        totals["lost"] += sum(1 for k in ref_held if held[k] == 0)
        totals["duplicated"] += sum(n - 1 for n in held.values() if n > 1)
        totals["eval_info_episodes"] += len(json.loads((out / "eval_info.json").read_text())["per_episode"])
    return {**totals, "identical_results": bool(identical)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=5, help="SIGKILLs of each command")
    parser.add_argument("--tasks", default="push_buttons,turn_tap")
    parser.add_argument("--demos", type=int, default=10, help="episodes per task collected")
    parser.add_argument("--shard-size", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes per task")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill times")
    parser.add_argument("--workdir", default=None, help="default: a temporary directory, removed at the end")
    parser.add_argument(
        "--train-policy-args", default="--max-epochs 30", help="extra arguments of `eril train-policy` (quick)"
    )
    args = parser.parse_args()
    rng = random.Random(args.seed)
    work = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="eril-fault-"))
    if work.exists() and any(work.iterdir()):
        raise SystemExit(f"--workdir {work} is not empty")
    work.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    try:
        col = ["collect", "--tasks", args.tasks, "--demos", str(args.demos), "--shard-size", str(args.shard_size)]
        col += ["--workers", str(args.workers)]
        ref_s = run(eril(*col, "--out", str(work / "ref")))
        print(f"reference collection: {ref_s:.1f} s")
        faults, rounds = kill_and_resume(eril(*col), work / "killed", args.kills, ref_s, rng)
        collection = {**faults, **compare_collections(work / "ref", rounds)}

        policy = work / "policy"
        run(eril("train-policy", str(work / "ref"), "--out", str(policy), "--tasks", args.tasks,
                 *args.train_policy_args.split()))  # fmt: skip
        ev = ["evaluate", "--policy", str(policy), "--tasks", args.tasks, "--episodes", str(args.episodes)]
        ev += ["--workers", str(args.workers)]
        ref_eval_s = run(eril(*ev, "--out", str(work / "eval_ref")))
        print(f"reference evaluation: {ref_eval_s:.1f} s")
        faults, rounds = kill_and_resume(eril(*ev), work / "eval_killed", args.kills, ref_eval_s, rng)
        evaluation = {**faults, **compare_evaluations(work / "eval_ref", rounds)}
    finally:
        if not args.workdir:
            shutil.rmtree(work, ignore_errors=True)
    print()
    print(f"{'':<12} {'kills':>5} {'episodes':>8} {'lost':>5} {'duplicated':>10} {'identical':>9}")
    for name, r in (("collect", collection), ("evaluate", evaluation)):
        identical = r.get("identical_work_labels", r.get("identical_results"))
        print(f"{name:<12} {r['kills']:>5} {r['episodes']:>8} {r['lost']:>5} {r['duplicated']:>10} {str(identical):>9}")
    print(f"\ncollection: {json.dumps(collection)}")
    print(f"evaluation: {json.dumps(evaluation)}")
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
