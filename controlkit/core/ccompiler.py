"""The C compiler that compiled CasADi functions (``compile=True``) are built with."""

from __future__ import annotations

import os
import shutil

__all__ = ["c_compiler"]


def c_compiler() -> str | None:
    """The C compiler ``compile=True`` uses: ``$CC`` if set, else ``cc`` or ``gcc`` on the PATH (None if none)."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("cc") or shutil.which("gcc")
