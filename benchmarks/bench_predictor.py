"""Energy-predictor cost on 2 cores: training time per task, inference time for a batch of 1024.

Run: python benchmarks/bench_predictor.py [--dataset DIR] [--tasks a,b]
Without --dataset, collects 30 push_buttons demos first.
"""

from __future__ import annotations

import argparse
import time

import torch

from benchmarks._data import benchmark_dataset
from eril.data.dataset import load_key_actions
from eril.predictor.train import PredictorConfig, task_rows, tensors, train_predictor


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--dataset", default=None)
    parser.add_argument("--tasks", default="push_buttons")
    args = parser.parse_args()
    tasks = args.tasks.split(",")
    frame = load_key_actions(benchmark_dataset(args.dataset, tasks), tasks)
    for task in tasks:
        rows = task_rows(frame, task)
        t0 = time.perf_counter()
        result = train_predictor(rows, PredictorConfig(), [task])
        wall = time.perf_counter() - t0
        m = result.metrics[task]
        print(
            f"{task}: training {wall:.1f} s ({m['epochs']} epochs, {m['n_train']} samples, 1 thread), "
            f"test MAE {m['mae_J']:.3f} J, Rel. {m['rel_pct']:.2f} %"
        )
        state, action, k, *_ = tensors(rows.sample(1024, replace=True, random_state=0))
        model = result.model
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with torch.no_grad():
                model(state, action, k)
                t0 = time.perf_counter()
                for _ in range(100):
                    model(state, action, k)
            print(f"  inference, batch 1024, {threads} thread(s): {1000 * (time.perf_counter() - t0) / 100:.2f} ms")


if __name__ == "__main__":
    main()
