"""What every ``controlkit`` subcommand shares: the usage error and output-directory checks."""

from __future__ import annotations

from pathlib import Path

__all__ = ["UsageError", "check_writable"]


class UsageError(Exception):
    """Bad command-line input: reported as one line on stderr, exit code 2."""


def check_writable(out: Path) -> None:
    """Create ``out`` (a directory) and check that files can be written in it."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".controlkit_write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UsageError(f"cannot write to --out {out}: {exc.strerror or exc}") from None
