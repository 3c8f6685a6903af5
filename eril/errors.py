"""The exceptions of eril's public interface: each says what happened and what to do.

Every error a user can cause (bad arguments, damaged files, changed inputs) is an
:class:`ErilError`; ``eril <command>`` prints its message as one line and exits with code 2.
"""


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
    says what differs and how to retrain (``--overwrite``) or where else to write.
    """


class ConfigError(ErilError, ValueError):
    """A setting outside its valid range (e.g. ``--lam nan``, ``--max-epochs 0``), refused
    before anything is computed or written."""
