"""The visual policy's cost: training samples/s, inference ms per key action, and one fine-tuning
step with and without the energy term (their ratio; target under 1.1).

    python benchmarks/bench_rvt.py DATASET [--task close_jar] [--batch 32] [--threads 1] [--device cpu]

DATASET must hold point clouds (``eril collect --point-cloud 4096``). Uses an untrained policy
of the default configuration and a predictor trained for a few epochs on the task (speed does
not depend on the weights). Inference is timed for the network alone and for a whole key action
as a rollout sees it (the environment rendering and fusing the four cameras, then the network).
Prints one table; the figures depend on the machine and its load (say which when you quote them).
Measured on the idle 2-core machine (close_jar, batch 32): 60.5 training samples/s on one
thread, 61.3 on two; fine-tuning step 0.53 s without and 0.54 s with the energy term (1.03x);
network 11.6 ms and cameras + fusion 53 ms per key action. 2026-12-18, the model reading the
hand's orientation, idle machine: 52.8 samples/s on one thread, steps 0.606 and 0.617 s
(1.02x), network 14.6 ms, cameras + fusion 69.6 ms. With the colour channels and stage 2 on
stage 1's belief (0.65 M parameters, idle machine, 2026-12-18 night): 51.5 samples/s, steps
0.622 and 0.631 s (1.015x), network 16.3 ms, cameras + fusion 58.0 ms. With the rotation chain
(0.69 M parameters; 2026-12-19, an idle but slower host): 47.5 samples/s, steps 0.674 without
and 0.658 s with the energy term (0.98x: within the noise of one run), network 18.1 ms,
cameras + fusion 75.0 ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.finetune.energy import energy_loss
from eril.policy.data import CLOUD_COLUMN, attach_clouds, expert_rows, index_batch, policy_batch
from eril.policy.factory import make_policy
from eril.policy.train import BCConfig, policy_config_for
from eril.predictor.train import PredictorConfig, task_rows, train_predictor
from eril.sim.point_cloud import decode_cloud
from eril.tasks.env import TaskEnv


def _time(fn, repeats: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--task", default="close_jar")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    info = read_info(args.dataset)["tasks"][args.task]
    config = policy_config_for(args.task, info, BCConfig(policy="rvt"))
    frame = load_key_actions(args.dataset, [args.task])
    rows = attach_clouds(expert_rows(frame), args.dataset, config)
    batch = index_batch(policy_batch(rows, config), torch.arange(min(args.batch, len(rows))))
    batch = {k: v.to(device) for k, v in batch.items()}
    policy = make_policy(config).to(device)
    predictor = train_predictor(
        task_rows(frame, args.task), PredictorConfig(max_epochs=5, patience=5, filtered=False), [args.task]
    ).model
    predictor = predictor.to(device).freeze()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    lam = 10.0

    def step(with_energy: bool) -> None:
        policy.train()
        output = policy(batch)
        loss, _ = policy.imitation_loss(output, batch)
        if with_energy:
            loss = loss + lam * energy_loss(predictor, output, batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    # Interleaved, medians: machine load drifts less between the two than over two separate runs.
    step(False), step(True)
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.repeats):
        for with_energy in (False, True):
            start = time.perf_counter()
            step(with_energy)
            times[with_energy].append(time.perf_counter() - start)
    plain, energy = (float(np.median(times[flag])) for flag in (False, True))
    n = batch["k"].shape[0]

    policy.eval().cpu()
    row = rows.iloc[0]
    observation = {
        "robot_state": row["observation.state"],
        "gripper_open": [row["action"][7]],
        "point_cloud": decode_cloud(row[CLOUD_COLUMN]),
    }
    network_s = _time(lambda: policy.select_action(observation, int(row["variation"]), 0), args.repeats)

    env = TaskEnv(args.task, point_cloud=config.point_cloud_points)
    env.reset(seed=1)
    observe_s = _time(env._observe, args.repeats)
    env.close()
    params = sum(p.numel() for p in policy.parameters())
    print(f"rvt, {params / 1e6:.2f} M parameters, batch {n}, {args.threads} thread(s), {args.device}, {args.task}")
    print("| measure | value |")
    print("|---|---:|")
    print(f"| training samples / s (imitation step) | {n / plain:.1f} |")
    print(f"| fine-tuning step without energy term [s] | {plain:.3f} |")
    print(f"| fine-tuning step with energy term [s] | {energy:.3f} |")
    print(f"| ratio with / without | {energy / plain:.3f} |")
    print(f"| inference, network [ms / key action] | {1000 * network_s:.1f} |")
    print(f"| observation: render 4 cameras + fuse [ms / key action] | {1000 * observe_s:.1f} |")


if __name__ == "__main__":
    main()
