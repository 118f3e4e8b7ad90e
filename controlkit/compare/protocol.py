"""The evaluation protocol's fixed seeds (docs/evaluation.md).

Settings are chosen on `TUNING_SEEDS` and reported on `REPORT_SEEDS`, which no setting was chosen on.
"""

from __future__ import annotations

__all__ = ["REPORT_SEEDS", "REPORT_SEEDS_20", "TUNING_SEEDS", "held_out"]

#: Seeds on which settings (presets, optimiser options, learning rates) are chosen.
TUNING_SEEDS: tuple[int, ...] = tuple(range(10))
#: Seeds on which chosen settings are reported; fixed before any run.
REPORT_SEEDS: tuple[int, ...] = tuple(range(100, 110))
#: The report seeds where 20 are run.
REPORT_SEEDS_20: tuple[int, ...] = tuple(range(100, 120))


def held_out(seeds) -> bool:
    """True when none of ``seeds`` is a tuning seed."""
    return not set(int(s) for s in seeds) & set(TUNING_SEEDS)
