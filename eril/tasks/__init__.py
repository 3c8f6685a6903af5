"""The 12 tasks of the paper (RLBench's, rebuilt in MuJoCo): a base class, one file per task."""

from eril.tasks.registry import TASK_NAMES, make_task, task_class

__all__ = ["TASK_NAMES", "make_task", "task_class"]
