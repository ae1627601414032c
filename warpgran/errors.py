"""Exceptions raised by warpgran.

Every message names the offending item, its value and what is allowed, so that a user can fix a scene or a
builder call without reading the source.
"""

__all__ = ["ConfigError", "CapacityError"]


class ConfigError(ValueError):
    """A parameter, scene entry or builder call is invalid (raised before anything runs)."""


class CapacityError(RuntimeError):
    """A fixed device capacity (neighbour slots per grain) was exceeded during a run.

    Raised by the host right after the chunk of steps in which the device counted the overflow; the state of
    the affected world is not trustworthy from that chunk on, so the run stops instead of dropping contacts.
    """
