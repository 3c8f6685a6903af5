"""What labelling every energy measure costs collection (issue 13 target: within 5 % of the work
proxy alone).

Run: python benchmarks/bench_measures.py [--tasks all] [--demos 3] [--repeats 3]

Runs the same scripted demos in one process (``DemoRunner``, as a collection worker does) and
prints, per repeat, the demo wall time (execution with the tracker's per-step contact flags
included) and the time to label every measure of every key action, against labelling the
paper's work alone. The contact flags cost inside the physics loop; to see that part, run this
script once more on a checkout from before the measures (its eril lacks ``eril.measures``; it
then times the work label only), e.g.::

    git worktree add /tmp/eril-before <commit> && PYTHONPATH=/tmp/eril-before python benchmarks/bench_measures.py
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import eril
from eril.tasks.demo import DemoRunner
from eril.tasks.registry import parse_task_list
from eril.work import step_work

try:
    from eril import measures

    if not measures.__file__.startswith(eril.__path__[0]):  # an editable install's module, not this checkout's
        measures = None
except ImportError:  # a checkout from before the measures
    measures = None


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--demos", type=int, default=3, help="episodes per task")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    tasks = parse_task_list(args.tasks)
    runners = {t: DemoRunner(t) for t in tasks}
    print(f"eril.measures: {'present' if measures else 'absent (before the measures)'}")
    walls = []
    for repeat in range(args.repeats):
        demo_s = label_s = work_s = 0.0
        actions = 0
        for runner in runners.values():
            for episode in range(args.demos):
                t0 = time.perf_counter()
                record = runner.run(episode % runner.task.num_variations, 1000 + episode)
                demo_s += time.perf_counter() - t0
                for ka in record.key_actions:
                    trace = ka.result.trace
                    t0 = time.perf_counter()
                    float(step_work(trace.tau, trace.q).sum())
                    work_s += time.perf_counter() - t0
                    if measures is not None:
                        t0 = time.perf_counter()
                        measures.label(trace)
                        label_s += time.perf_counter() - t0
                    actions += 1
        walls.append(demo_s)
        line = f"repeat {repeat}: demos {demo_s:7.2f} s ({actions} key actions), work label {1e3 * work_s:6.1f} ms"
        if measures is not None:
            line += (
                f", all {len(measures.MEASURES)} measures {1e3 * label_s:6.1f} ms "
                f"(+{100 * (label_s - work_s) / demo_s:.2f} % of the demo time)"
            )
        print(line)
    print(f"demo wall time: min {min(walls):.2f} s, median {np.median(walls):.2f} s over {args.repeats} repeats")


if __name__ == "__main__":
    main()
