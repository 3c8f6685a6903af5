"""eril: energy-regularised imitation learning for robot manipulation.

The pipeline, in package order: ``robot`` and ``sim`` (simulate and meter work) ->
``tasks`` -> ``data`` (collect, filter) -> ``predictor`` -> ``policy`` -> ``finetune`` ->
``evaluate`` -> ``report``.
"""

import os as _os

# MuJoCo picks its GL backend when it is first imported: on a headless machine default to
# EGL before any submodule imports mujoco (set MUJOCO_GL=osmesa to use OSMesa instead).
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

__version__ = "0.1.0"
