"""Markdown and LaTeX tables in the paper's formats."""

from __future__ import annotations

from collections.abc import Sequence

# Short names used in the paper's tables.
PAPER_NAMES = {
    "close_jar": "Close Jar",
    "light_bulb_in": "Light Bulb In",
    "open_drawer": "Open Drawer",
    "place_shape_in_shape_sorter": "Shape Sorter",
    "place_wine_at_rack_location": "Place Wine",
    "push_buttons": "Push Buttons",
    "put_item_in_drawer": "Put Item Drawer",
    "reach_and_drag": "Reach and Drag",
    "stack_blocks": "Stack Blocks",
    "stack_cups": "Stack Cups",
    "sweep_to_dustpan_of_size": "Sweep Dustpan",
    "turn_tap": "Turn Tap",
}


def paper_name(task: str) -> str:
    return PAPER_NAMES.get(task, task)


def _fmt(value: object, digits: int) -> str:
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[object]], digits: int = 2) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(_fmt(v, digits) for v in row) + " |")
    return "\n".join(lines) + "\n"


def latex_table(
    headers: Sequence[str],
    rows: Sequence[Sequence[object]],
    caption: str,
    label: str,
    digits: int = 2,
    midrule_before_last: bool = True,
) -> str:
    escape = lambda s: str(s).replace("%", r"\%").replace("_", r"\_")  # noqa: E731
    cols = "l" + "c" * (len(headers) - 1)
    out = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{escape(caption)}}}",
        rf"\label{{{label}}}",
        r"\scriptsize",
        rf"\begin{{tabular}}{{{cols}}}",
        r"\toprule",
        " & ".join(escape(h) for h in headers) + r" \\",
        r"\midrule",
    ]
    for i, row in enumerate(rows):
        if midrule_before_last and i == len(rows) - 1 and len(rows) > 1:
            out.append(r"\midrule")
        out.append(" & ".join(escape(_fmt(v, digits)) for v in row) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"
