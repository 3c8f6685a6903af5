"""Task names -> task classes (imported lazily: one module per task)."""

from __future__ import annotations

import importlib

from eril.errors import ErilError

# The paper's 12 tasks; each lives in eril/tasks/<name>.py and defines one Task subclass.
TASK_NAMES: tuple[str, ...] = (
    "close_jar",
    "light_bulb_in",
    "open_drawer",
    "place_shape_in_shape_sorter",
    "place_wine_at_rack_location",
    "push_buttons",
    "put_item_in_drawer",
    "reach_and_drag",
    "stack_blocks",
    "stack_cups",
    "sweep_to_dustpan_of_size",
    "turn_tap",
)


class UnknownTaskError(ErilError, KeyError):
    def __str__(self) -> str:  # KeyError would print the repr of the message
        return str(self.args[0])


def task_class(name: str):
    """The Task subclass for ``name``; an unknown name lists the valid ones."""
    if name not in TASK_NAMES:
        raise UnknownTaskError(f"unknown task {name!r}; valid tasks: {', '.join(TASK_NAMES)}")
    module = importlib.import_module(f"eril.tasks.{name}")
    from eril.tasks.base import Task

    for value in vars(module).values():
        if isinstance(value, type) and issubclass(value, Task) and value is not Task and value.name == name:
            return value
    raise ImportError(f"eril.tasks.{name} defines no Task subclass named {name!r}")


def make_task(name: str):
    return task_class(name)()


def parse_task_list(spec: str) -> list[str]:
    """'all' or a comma-separated list of names -> validated names."""
    if spec.strip() == "all":
        return list(TASK_NAMES)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    for n in names:
        if n not in TASK_NAMES:
            raise UnknownTaskError(f"unknown task {n!r}; valid tasks: {', '.join(TASK_NAMES)}")
    return names
