"""What every run directory shares: an identity marker that foreign files cannot match, and one writer.

A run directory (a comparison's store, an MC-PILCO run, a learned-model MPC run) says what it is
in its ``config.json``: a ``"format"`` entry such as ``"controlkit.MCPilco/1"``. `claim` tells a
new directory from one that holds a run of that format, and refuses anything else without touching
it: a file, a directory with other files in it, a ``config.json`` that is not a run's or is
another kind of run's. `RunLock` makes one process at a time the directory's writer: it creates
``.lock`` (holding the writer's pid, host and start time) exclusively, refuses a second writer
with one line that names the holder, and takes over a lock left by a process of this host that
no longer runs. `RunDir` puts them together for one kind of run: start or resume, one writer, its
JSON files written atomically and read back checked, a damaged file named with what to do.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .io import atomic_write_text

__all__ = ["LOCK_NAME", "RunDir", "RunDirError", "RunLock", "check_identity", "claim", "identity_diff"]

LOCK_NAME = ".lock"


class RunDirError(ConfigError):
    """A run directory that cannot be used as asked (another's, another writer's, damaged); says what to do."""


def _read_config(run: Path) -> dict[str, Any] | None:
    f = run / "config.json"
    if not f.is_file():
        return None
    try:
        d = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise RunDirError(f"{f} is damaged ({str(exc).splitlines()[0][:80]}); it cannot be read as a run: "
                          "restore it or choose another directory") from None
    if not isinstance(d, dict):
        raise RunDirError(f"{f} is not a run's config.json (no JSON object); choose another directory")
    return d


def claim(run: str | os.PathLike[str], fmt: str, *, what: str,
          legacy: Callable[[dict[str, Any]], bool] | None = None) -> bool:
    """Whether ``run`` holds a run of format ``fmt`` (True) or is new (False: missing or empty).

    Args:
        run: The directory.
        fmt: The format name written in the run's ``config.json`` (``"format"``).
        what: What such a run is called in messages ("MC-PILCO run", "comparison").
        legacy: Recognises a ``config.json`` written before the format marker existed.

    Raises:
        RunDirError: ``run`` is a file, a non-empty directory without a run, or holds a
            ``config.json`` that is not a run of this format. Nothing is written or removed.
    """
    run = Path(run)
    if run.exists() and not run.is_dir():
        raise RunDirError(f"{run} is a file; give a directory for the {what}")
    if not run.is_dir():
        return False
    cfg = _read_config(run)
    if cfg is None:
        if any(p.name != LOCK_NAME for p in run.iterdir()):
            raise RunDirError(f"{run} is not empty and holds no {what}; choose an empty or new directory")
        return False
    stored = cfg.get("format")
    if stored == fmt or (stored is None and legacy is not None and legacy(cfg)):
        return True
    kind = f"a {stored!r} run" if isinstance(stored, str) else "files that are not a controlkit run"
    raise RunDirError(f"{run} holds {kind} (its config.json), not a {what}; nothing was changed: choose another "
                      "directory")


def identity_diff(stored: Any, asked: Any, path: str = "") -> list[str]:
    """The differences between two JSON-ready identities, one line each: ``key.sub (stored ..., asked ...)``."""
    if isinstance(stored, dict) and isinstance(asked, dict):
        out = []
        for k in sorted(set(stored) | set(asked)):
            out += identity_diff(stored.get(k), asked.get(k), f"{path}.{k}" if path else str(k))
        return out
    if stored == asked:
        return []
    return [f"{path} (stored {json.dumps(stored, default=str)[:60]}, asked {json.dumps(asked, default=str)[:60]})"]


def check_identity(run: str | os.PathLike[str], identity: dict[str, Any], *, what: str,
                   ignore: tuple[str, ...] = (),
                   normalize: Callable[[dict[str, Any]], dict[str, Any]] | None = None) -> None:
    """Raise `RunDirError` if the run in ``run`` is not the one ``identity`` describes (nothing stored: no error).

    Args:
        run: The run directory (its ``config.json`` holds the identity's keys).
        identity: The keys of ``config.json`` that define the run.
        what: The run's name in messages.
        ignore: Differences that a resumed run may have (prefixes of `identity_diff` lines, e.g.
            ``"config.n_trials "``: more trials continue the same run).
        normalize: Brings the stored identity to the current form first (a run saved by an earlier release).
    """
    cfg = _read_config(Path(run))
    if cfg is None:
        return
    stored = {k: cfg.get(k) for k in identity}
    if normalize is not None:
        stored = normalize(stored)
    asked = json.loads(json.dumps(identity, default=str))
    diffs = [d for d in identity_diff(stored, asked) if not d.startswith(ignore)]
    if diffs:
        raise RunDirError(f"{run} holds another {what}; differing: {'; '.join(diffs[:6])}"
                    + (f" and {len(diffs) - 6} more" if len(diffs) > 6 else "")
                    + "; resume it with its own settings or choose another directory")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it runs
        return True
    return True


class RunLock:
    """The one-writer lock of a run directory (a context manager; re-entrant within a process).

    Args:
        run: The directory (created if missing).
        what: What the directory holds, for messages.
    """

    _held: dict[str, int] = {}

    def __init__(self, run: str | os.PathLike[str], *, what: str = "run") -> None:
        self.run, self.what = Path(run), what
        self.path = self.run / LOCK_NAME
        self._key = str(self.path.resolve())

    def _holder(self) -> dict[str, Any] | None:
        try:
            d = json.loads(self.path.read_text())
            return d if isinstance(d, dict) else {}
        except FileNotFoundError:
            return None
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            return {}  # being written, or damaged: treated as held

    def acquire(self) -> RunLock:
        """Take the lock, or raise `RunDirError` naming the process that holds it."""
        if self._held.get(self._key):
            self._held[self._key] += 1
            return self
        self.run.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                h = self._holder()
                if h is None:
                    continue  # released meanwhile: try again
                pid, host = h.get("pid"), h.get("host")
                if host == me["host"] and isinstance(pid, int) and not _alive(pid):
                    self.path.unlink(missing_ok=True)  # stale: its process is gone
                    continue
                who = f"pid {pid} on {host}" if pid is not None else "another process"
                raise RunDirError(f"{self.run} is in use by {who} (since {h.get('started', '?')}): one writer per "
                                  f"{self.what}; wait for it to finish, or remove {self.path} if that process is "
                                  "gone") from None
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps(me))
            self._held[self._key] = 1
            return self
        raise RunDirError(f"could not take {self.path}: it changes hands repeatedly; try again")

    def release(self) -> None:
        """Give the lock back (the outermost release removes the file)."""
        n = self._held.get(self._key, 0)
        if n > 1:
            self._held[self._key] = n - 1
            return
        self._held.pop(self._key, None)
        h = self._holder()
        if h is not None and h.get("pid") == os.getpid():
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


class RunDir:
    """A run directory of one format: what every run store of controlkit does the same way.

    A comparison's store, an MC-PILCO run, a learned-model MPC run and a reinforcement-learning run
    each build one with their format and name; the files particular to each (cells, trials,
    iterations, a policy) are theirs.

    Args:
        path: The directory.
        fmt: The format name in its ``config.json`` (``"controlkit.MCPilco/1"``).
        what: What such a run is called in messages ("MC-PILCO run").
        legacy: Recognises a ``config.json`` written before the format marker existed.
        resumable: Differences of identity a resume may have (`check_identity`'s ``ignore``).
        normalize: Brings a stored identity to the current form (`check_identity`'s ``normalize``).
        error: The `RunDirError` subclass raised (a learner's own, say).
    """

    def __init__(self, path: str | os.PathLike[str], fmt: str, *, what: str,
                 legacy: Callable[[dict[str, Any]], bool] | None = None, resumable: tuple[str, ...] = (),
                 normalize: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
                 error: type[RunDirError] = RunDirError) -> None:
        self.path, self.fmt, self.what = Path(path), fmt, what
        self._legacy, self._resumable, self._normalize, self._error = legacy, resumable, normalize, error

    def _own(self, exc: RunDirError) -> RunDirError:
        """``exc`` as this run's error type."""
        return exc if isinstance(exc, self._error) else self._error(str(exc))

    def holds_run(self) -> bool:
        """Whether the directory holds a run of this format (False: missing or empty); `claim` refuses the rest."""
        try:
            return claim(self.path, self.fmt, what=self.what, legacy=self._legacy)
        except RunDirError as exc:
            raise self._own(exc) from None

    def check(self, identity: dict[str, Any]) -> None:
        """Raise if the stored run is not the one ``identity`` describes (the resumable settings excepted)."""
        try:
            check_identity(self.path, identity, what=self.what, ignore=self._resumable, normalize=self._normalize)
        except RunDirError as exc:
            raise self._own(exc) from None

    def start(self, identity: dict[str, Any], **extra: Any) -> bool:
        """Resume the stored run if it is this one (True), or begin a new one (False).

        A new run's ``config.json`` holds the format, ``identity`` and ``extra`` (what describes the
        run without defining it: states, input bounds). A stored run that differs raises.
        """
        if self.holds_run():
            self.check(identity)
            return True
        self.write_config(identity, **extra)
        return False

    def write_config(self, identity: dict[str, Any], **extra: Any) -> None:
        """Write ``config.json``: the format, ``identity`` and ``extra``."""
        self.write_json("config.json", {"format": self.fmt, **identity, **extra}, indent=2)

    def lock(self) -> RunLock:
        """The directory's one-writer lock (a context manager)."""
        return RunLock(self.path, what=self.what)

    def write_json(self, name: str, obj: Any, *, indent: int | None = None) -> None:
        """Write ``name`` atomically (a reader sees the old file or the new one, never a part)."""
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.path / name, json.dumps(obj, indent=indent, default=str, allow_nan=True))

    def read_json(self, name: str, *, check: Callable[[Any], str | None] | None = None,
                  recover: str = "start the run in a new directory") -> Any:
        """``name`` parsed, or None if it does not exist; a damaged one raises, naming the file and ``recover``.

        Args:
            name: The file, relative to the directory.
            check: Returns what is wrong with the parsed value (None: nothing).
            recover: What to do about a damaged file, for the message.
        """
        f = self.path / name
        if not f.is_file():
            return None
        try:
            value = json.loads(f.read_text())
            wrong = check(value) if check is not None else None
        except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
            wrong = str(exc).splitlines()[0][:80]
        if wrong:
            raise self._own(RunDirError(f"{f} is damaged ({wrong}); {recover}"))
        return value
