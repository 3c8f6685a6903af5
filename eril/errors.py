"""The exceptions of eril's public interface: each says what happened and what to do.

Every error a user can cause (bad arguments, damaged files, changed inputs) is an
:class:`ErilError`; ``eril <command>`` prints its message as one line and exits with code 2.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

log = logging.getLogger(__name__)


class ErilError(Exception):
    """Base class of eril's errors."""


class InvalidActionError(ErilError):
    """A key action that cannot be executed: NaN values, an unreachable or unplannable target.

    The episode that issued it ends as a failure (RLBench's protocol); the process goes on.
    """


class SimulationError(ErilError):
    """The physics became unstable (non-finite state or MuJoCo's bad-acceleration reset)."""


class ResumeError(ErilError):
    """An existing output was made from other inputs or settings than the ones asked for now.

    Resuming would keep (or mix in) a result that does not belong to this command; the message
    says what differs and how to retrain (``--overwrite``) or where else to write. ``reason``:
    what differs, without the advice (a caller with other options gives its own).
    """

    def __init__(self, message: str, reason: str = ""):
        super().__init__(message)
        self.reason = reason or message


class ConfigError(ErilError, ValueError):
    """A setting outside its valid range (e.g. ``--lam nan``, ``--max-epochs 0``), refused
    before anything is computed or written."""


def read_json_object(path: Path, error: type[ErilError], what: str) -> dict:
    """The JSON object in ``path``, or ``error`` naming the file and saying ``what`` is corrupt."""
    try:
        data = json.loads(Path(path).read_text())
    except UnicodeDecodeError as exc:
        raise error(f"{path} is not text (binary data); {what} is corrupt") from exc
    except json.JSONDecodeError as exc:
        raise error(f"{path} is not valid JSON ({exc}); {what} is corrupt") from exc
    except OSError as exc:
        raise error(f"{path} cannot be read ({exc.strerror or exc})") from exc
    if not isinstance(data, dict):
        raise error(f"{path} holds a JSON {type(data).__name__}, not an object; {what} is corrupt")
    return data


def failure_reason(exc: Exception, context: str) -> str:
    """``"Type: message"`` of a failure inside one key action or demo attempt.

    ErilError is what eril detects itself (InvalidActionError incl. TimingError,
    SimulationError); anything else is a library (mink, OMPL, toppra, MuJoCo) failing on this
    geometry, logged with its traceback, and still only that action's or attempt's failure.
    """
    if not isinstance(exc, ErilError):
        log.warning("%s: unexpected %s", context, type(exc).__name__, exc_info=exc)
    return f"{type(exc).__name__}: {exc}"
