"""Exceptions raised by warpgran.

Every message names the offending item, its value and what is allowed, so that a user can fix a scene or a
builder call without reading the source.
"""

__all__ = ["ConfigError", "RunError", "CapacityError", "ResultsFileError"]


class ConfigError(ValueError):
    """A parameter, scene entry or builder call is invalid (raised before anything runs)."""


class RunError(RuntimeError):
    """A run cannot go on, for a reason its one-line message names (a scene whose fills never clog enough, a
    capacity too small): a result of the input, not a bug in warpgran."""


class CapacityError(RunError):
    """A fixed device capacity (neighbour slots per grain) was exceeded during a run.

    Raised by the host right after the chunk of steps in which the device counted the overflow; the state of
    the affected world is not trustworthy from that chunk on, so the run stops instead of dropping contacts.
    """


class ResultsFileError(ConfigError):
    """A results or settle file given to warpgran is missing, unreadable (truncated, corrupted, not HDF5) or not
    of the layout docs/results.md describes. The message is one line naming the file and what is wrong."""
