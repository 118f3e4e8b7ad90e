"""controlkit.compare: controllers × scenarios × seeds -> a tidy table, plots and a report.

>>> from controlkit.compare import compare
>>> res = compare(["qube/balance", "mcpilco-cartpole/balance"], ["lqr", "zero"], seeds=5)   # doctest: +SKIP
>>> res.table("success"); res.summary(); res.save("out")                                    # doctest: +SKIP

Plots (`controlkit.compare.plots`) import matplotlib lazily.
"""

from .cells import CellResult, CellSpec, ControllerSpec, cell_rngs, run_cell
from .results import Results
from .run import compare, load_store, plan

__all__ = ["CellResult", "CellSpec", "ControllerSpec", "Results", "cell_rngs", "compare", "load_store", "plan",
           "run_cell"]
