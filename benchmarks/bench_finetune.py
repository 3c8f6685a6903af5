"""One fine-tuning step with and without the energy term, as a ratio (target < 1.1).

Run: python benchmarks/bench_finetune.py [--dataset DIR] [--task NAME] [--batch 64]
Times forward + L_task (+ frozen predictor + L_energy) + backward + LAMB step of the
default policy (eril.policy.DEFAULT_POLICY), same batches, same run.
"""

from __future__ import annotations

import argparse
import time

import torch
from pytorch_optimizer import Lamb

from benchmarks._data import benchmark_dataset
from eril.data.dataset import load_key_actions
from eril.data.schema import read_info
from eril.finetune.energy import energy_loss
from eril.policy.data import index_batch, policy_batch
from eril.policy.train import BCConfig, policy_config_for, train_policy
from eril.predictor.train import PredictorConfig, task_rows, train_predictor


def time_steps(policy, predictor, batch, steps: int, size: int = 64) -> float:
    optimizer = Lamb(policy.parameters(), lr=1e-4)
    n = batch["action"].shape[0]
    t0 = time.perf_counter()
    for i in range(steps):
        idx = torch.arange(i * size, i * size + size) % n
        b = index_batch(batch, idx)
        out = policy(b)
        loss, _ = policy.imitation_loss(out, b)
        if predictor is not None:
            loss = loss + 10.0 * energy_loss(predictor, out, b)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return (time.perf_counter() - t0) / steps


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--dataset", default=None)
    parser.add_argument("--task", default="push_buttons")
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(1)
    dataset = benchmark_dataset(args.dataset, [args.task])
    frame = load_key_actions(dataset, [args.task])
    rows = frame[frame["task"] == args.task]
    config = BCConfig(max_epochs=50)
    policy_config = policy_config_for(args.task, read_info(dataset)["tasks"][args.task], config)
    policy, _ = train_policy(rows, policy_config, config)
    # Unfiltered: the step's cost does not depend on which rows trained the predictor.
    predictor_config = PredictorConfig(max_epochs=50, filtered=False)
    predictor = train_predictor(task_rows(frame, args.task), predictor_config, [args.task]).model
    predictor.freeze()
    batch = policy_batch(rows[rows["episode_success"]], policy.config)
    time_steps(policy, None, batch, 20)  # warm-up
    for size in (64, 512):
        plain, energy = [], []
        for _ in range(3):  # interleaved, so that machine load affects both alike
            plain.append(time_steps(policy, None, batch, args.steps, size))
            energy.append(time_steps(policy, predictor, batch, args.steps, size))
        p, e = min(plain), min(energy)
        print(
            f"fine-tuning step, batch {size}, 1 thread: L_task only {1000 * p:.2f} ms, "
            f"L_task + lambda L_energy {1000 * e:.2f} ms, ratio {e / p:.3f}"
        )


if __name__ == "__main__":
    main()
