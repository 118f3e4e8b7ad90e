"""Progress reporting that behaves in a terminal and in a log.

On a terminal the bar is tqdm's. When the stream is not a terminal (a CI log, ``2> file``, a
pipe) a redrawn bar would leave every frame on one line of carriage returns; there a bar prints
one plain line each time another tenth of the work is done, and at the end, and a transient bar
(``leave=False``, an inner loop's) prints nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any, TextIO

from tqdm import tqdm

__all__ = ["PlainProgress", "progress"]


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class PlainProgress:
    """A tqdm-like counter that writes a plain line at every tenth of ``total`` (and when closed).

    Supports what controlkit's loops use of tqdm: iteration, ``update``, ``set_postfix``,
    ``set_postfix_str``, ``close`` and use as a context manager.
    """

    def __init__(self, iterable: Iterable[Any] | None = None, *, total: int | None = None, initial: int = 0,
                 desc: str = "", unit: str = "it", leave: bool = True, stream: TextIO | None = None) -> None:
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        self.total, self.n, self.desc, self.unit, self.leave = total, int(initial), desc, unit, leave
        self.stream = stream if stream is not None else sys.stderr
        self._t0 = time.perf_counter()
        self._postfix = ""
        self._tenth = self._tenths()
        self._closed = False

    def _tenths(self) -> int:
        return (10 * self.n) // self.total if self.total else 0

    def _line(self) -> None:
        if not self.leave:
            return
        of = f"/{self.total}" if self.total else ""
        pct = f" ({100 * self.n / self.total:.0f} %)" if self.total else ""
        post = f", {self._postfix}" if self._postfix else ""
        print(f"{self.desc}: {self.n}{of} {self.unit}{pct}, {time.perf_counter() - self._t0:.0f} s{post}",
              file=self.stream, flush=True)

    def update(self, n: int = 1) -> None:
        """Count ``n`` more; print a line when another tenth is done."""
        self.n += int(n)
        t = self._tenths()
        if t > self._tenth:
            self._tenth = t
            self._line()

    def set_postfix(self, ordered_dict: dict[str, Any] | None = None, refresh: bool = True, **kwargs: Any) -> None:
        """Values shown at the end of the next line."""
        items = {**(ordered_dict or {}), **kwargs}
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        """A string shown at the end of the next line."""
        self._postfix = str(s)

    def close(self) -> None:
        """Print the final line unless the last tenth already did."""
        if self._closed:
            return
        self._closed = True
        if not (self.total and self.n >= self.total and self._tenth >= 10):  # the 100 % line was not printed
            self._line()

    def __iter__(self) -> Iterator[Any]:
        if self.iterable is None:
            raise TypeError("this progress counter wraps no iterable")
        try:
            for x in self.iterable:
                yield x
                self.update(1)
        finally:
            self.close()

    def __enter__(self) -> PlainProgress:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def progress(iterable: Iterable[Any] | None = None, *, total: int | None = None, initial: int = 0, desc: str = "",
             unit: str = "it", enabled: bool = True, leave: bool = True, stream: TextIO | None = None) -> Any:
    """A progress bar over ``iterable`` (or ``total`` units): tqdm on a terminal, `PlainProgress` elsewhere.

    ``enabled=False`` gives a silent counter (tqdm disabled).
    """
    stream = stream if stream is not None else sys.stderr
    if not enabled:
        return tqdm(iterable, total=total, initial=initial, disable=True)
    if _is_terminal(stream):
        return tqdm(iterable, total=total, initial=initial, desc=desc, unit=unit, leave=leave, file=stream)
    return PlainProgress(iterable, total=total, initial=initial, desc=desc, unit=unit, leave=leave, stream=stream)
