"""The installed entry points of a group, read once per process.

Reading them scans every installed distribution's metadata (about 10 ms here); a comparison builds a
plant, a task and a scenario in every cell, so the lookups are cached. Packages installed while a
process runs are seen after `installed.cache_clear()`.
"""

from __future__ import annotations

from functools import cache
from importlib.metadata import EntryPoint, entry_points

__all__ = ["installed"]


@cache
def installed(group: str) -> dict[str, EntryPoint]:
    """``{name: EntryPoint}`` of the entry-point ``group``."""
    return {ep.name: ep for ep in entry_points(group=group)}
