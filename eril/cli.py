"""``eril <command>``: the command-line interface."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from eril.errors import ErilError


def _cmd_demo(args: argparse.Namespace) -> int:
    from eril.sim.showcase import build_showcase_sim, run_showcase

    start = time.perf_counter()
    sim = build_showcase_sim(seed=args.seed)
    rows = run_showcase(sim)
    elapsed = time.perf_counter() - start
    print(
        f"{'k':>2}  {'key action':<14} {'motion':<10} {'work [J]':>9} {'steps':>6} {'|dq| [rad]':>10} "
        f"{'err [mm]':>8} {'collided':>8}  gripper"
    )
    total = 0.0
    for k, (label, _action, r) in enumerate(rows):
        total += r.work
        grip = (
            ("grasped " + ",".join(r.grasped))
            if r.grasped
            else ("released " + ",".join(r.released) if r.released else "")
        )
        print(
            f"{k:>2}  {label:<14} {r.motion:<10} {r.work:>9.2f} {r.n_steps:>6} {r.joint_path_length:>10.3f} "
            f"{1000 * r.position_error:>8.2f} {str(r.collided):>8}  {grip}"
        )
    steps = sum(r.n_steps for _, _, r in rows)
    print(
        f"total work E = {total:.2f} J over {steps} physics steps ({steps * sim.model.opt.timestep:.2f} s simulated, "
        f"{elapsed:.2f} s wall)"
    )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        record = {
            "config": {"seed": args.seed, "sim": repr(sim.config)},
            "key_actions": [
                {
                    "label": label,
                    "action": action.tolist(),
                    "work_J": r.work,
                    "n_steps": r.n_steps,
                    "joint_path_length_rad": r.joint_path_length,
                    "motion": r.motion,
                    "collided": r.collided,
                    "position_error_m": r.position_error,
                    "grasped": r.grasped,
                    "released": r.released,
                }
                for label, action, r in rows
            ],
            "trajectory_work_J": total,
        }
        (out / "demo.json").write_text(json.dumps(record, indent=2))
        print(f"wrote {out / 'demo.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eril", description="Energy-regularised imitation learning (MuJoCo Panda).")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="execute a scripted sequence of key actions and print the work per key action")
    demo.add_argument("--seed", type=int, default=0, help="seed of the planner and IK restarts")
    demo.add_argument("--out", type=str, default=None, help="directory for demo.json (actions, work, config)")
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ErilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
