"""Atomic file writes (a result is complete or absent, never half-written); a saved object's config read back."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_write", "atomic_write_text", "read_saved_config", "save_npz"]


def _mode(path: Path) -> int:
    """The mode a new file gets (0666 less the umask), or the existing file's, so neither changes."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        return 0o666 & ~_umask()


def _umask() -> int:
    try:  # Linux: read it without changing it (os.umask is process-wide, other threads would see 0)
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place.

    The file gets the mode an ordinary ``open(path, "w")`` would give it: the umask's for a new
    file, the old mode for a replaced one (``mkstemp`` alone would make every file 0600).
    """
    path = Path(path)
    mode = _mode(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write text atomically."""
    return atomic_write(path, lambda p: Path(p).write_text(text))


def save_npz(path: str | os.PathLike[str], **arrays: Any) -> Path:
    """``np.savez`` atomically (through a file object, so no ".npz" is appended to the name)."""

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    return atomic_write(path, write)


def read_saved_config(directory: str | os.PathLike[str], fmt: str, what: str) -> dict[str, Any]:
    """``directory/config.json`` of a saved ``what`` of format ``fmt``, checked.

    Raises:
        FileNotFoundError: there is no ``config.json``.
        ValueError: it is damaged, or holds something else than a ``fmt``.
    """
    f = Path(directory) / "config.json"
    if not f.is_file():
        raise FileNotFoundError(f"{Path(directory)} holds no saved {what} (no config.json)")
    try:
        cfg = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{f} is damaged ({str(exc)[:80]})") from None
    if not isinstance(cfg, dict) or cfg.get("format") != fmt:
        raise ValueError(f"{Path(directory)} does not hold a saved {what}")
    return cfg
