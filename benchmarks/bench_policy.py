"""Policy cost: behaviour-cloning time per task and inference time per key action, per policy.

    python benchmarks/bench_policy.py DATASET [--tasks push_buttons,stack_blocks] [--policies object_frame,state_mlp]

Trains each registered policy (BCConfig defaults, 1 thread) on each task of a collected
dataset and times ``select_action`` on that task's held-out observations. Prints a table; the
figures depend on the machine and its load (say which when you quote them).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.policy import registered_policies
from eril.policy.data import expert_rows
from eril.policy.train import BCConfig, policy_config_for, train_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--tasks", default="push_buttons,stack_blocks")
    parser.add_argument("--policies", default=",".join(registered_policies()))
    parser.add_argument("--max-epochs", type=int, default=BCConfig().max_epochs)
    args = parser.parse_args()
    torch.set_num_threads(1)
    info = read_info(args.dataset)
    print("| policy | task | key actions | train s | epochs | inference ms / key action |")
    print("|---|---|---:|---:|---:|---:|")
    for task in args.tasks.split(","):
        frame = load_key_actions(args.dataset, [task])
        rows = expert_rows(frame)
        for name in args.policies.split(","):
            config = BCConfig(policy=name, max_epochs=args.max_epochs)
            t0 = time.perf_counter()
            policy, record = train_policy(rows, policy_config_for(task, info["tasks"][task], config), config)
            train_s = time.perf_counter() - t0
            val = rows[rows["episode"].isin(record["val_episodes"])].head(50)
            observations = [
                {
                    "robot_state": np.asarray(r["observation.state"]),
                    "task_state": np.asarray(r["observation.task_state"]),
                    "gripper_open": np.array([r["action"][7]]),
                }
                for _, r in val.iterrows()
            ]
            t0 = time.perf_counter()
            for obs, (_, r) in zip(observations, val.iterrows(), strict=True):
                policy.select_action(obs, int(r["variation"]), int(r["k"]))
            infer_ms = 1000 * (time.perf_counter() - t0) / len(observations)
            epochs = len(record["history"]["val_loss"])
            print(f"| {name} | {task} | {len(rows)} | {train_s:.1f} | {epochs} | {infer_ms:.2f} |", flush=True)


if __name__ == "__main__":
    main()
