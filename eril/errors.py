"""The exceptions of eril's public interface: each says what happened and what to do."""


class ErilError(Exception):
    """Base class of eril's errors."""


class InvalidActionError(ErilError):
    """A key action that cannot be executed: NaN values, an unreachable or unplannable target.

    The episode that issued it ends as a failure (RLBench's protocol); the process goes on.
    """


class SimulationError(ErilError):
    """The physics became unstable (non-finite state or MuJoCo's bad-acceleration reset)."""
