"""Compiled NLP solvers, cached on disk by a hash of the problem.

CasADi generates the C of an NLP's functions (objective, constraints, their derivatives and the
Lagrangian Hessian) from a built solver; compiled into a shared library, ``casadi.nlpsol`` loads
it instead of evaluating the expressions in its virtual machine. On the cart-pole swing-up
(N = 50) that halves the time per control step (BENCHMARKS.md). Compiling takes seconds (about 18 s
for that problem), so the library is kept in a cache directory under a key made of the problem's
serialised functions, the solver plugin and its options, the CasADi version and the compiler
command: the same problem built again loads it in milliseconds, a changed one gets its own file.

The cache directory is ``$CONTROLKIT_CACHE/nlp`` if set, else ``~/.cache/controlkit/nlp``.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca

from ...core.ccompiler import c_compiler
from ...core.errors import ConfigError

__all__ = ["CFLAGS", "cache_dir", "compiled_function", "compiled_nlpsol", "problem_key"]

#: Flags of the compile (part of the cache key). -O1: -O2/-O3 compile several times longer for the
#: large generated sources and run no faster here.
CFLAGS = ("-O1", "-fPIC", "-shared")


def cache_dir() -> Path:
    """Where compiled solvers are kept (created on first use)."""
    root = os.environ.get("CONTROLKIT_CACHE")
    return Path(root).expanduser() / "nlp" if root else Path.home() / ".cache" / "controlkit" / "nlp"


def problem_key(nlp: dict[str, ca.SX], plugin: str, opts: dict[str, Any], compiler: str) -> str:
    """A hex digest naming the compiled form of ``nlp`` solved by ``plugin`` with ``opts``."""
    fn = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    parts = [fn.serialize(), plugin, json.dumps(opts, sort_keys=True, default=str), ca.__version__,
             compiler, " ".join(CFLAGS)]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:24]


def _compile(name: str, key: str, write_source: Any) -> Path:
    """The cached library ``name_key.so``, compiled from the C that ``write_source(file_name)`` writes."""
    cc = c_compiler()
    if cc is None:
        raise ConfigError("compile=True needs a C compiler: none found (set $CC or install cc/gcc), "
                          "or leave compile off to use CasADi's virtual machine")
    folder = cache_dir()
    lib = folder / f"{name}_{key}.so"
    if not lib.exists():
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            src = Path(tmp) / f"{name}_{key}.c"
            out = Path(tmp) / lib.name
            # CasADi's code generators write a bare file name into the working directory
            here = os.getcwd()
            try:
                os.chdir(tmp)
                write_source(src.name)
            finally:
                os.chdir(here)
            done = subprocess.run([cc, *CFLAGS, str(src), "-o", str(out)], capture_output=True, text=True)
            if done.returncode != 0:
                raise ConfigError(f"compiling {name!r} failed: {done.stderr.strip()[-300:]}")
            os.replace(out, lib)  # atomic: a concurrent build sees the whole library or none
    return lib


def compiled_function(fn: ca.Function) -> tuple[ca.Function, str]:
    """``fn`` evaluated as compiled C (``casadi.external`` of a cached library): (function, library path).

    Raises:
        ConfigError: no C compiler was found, or the compile failed.
    """
    cc = c_compiler() or ""
    key = hashlib.sha256("\0".join([fn.serialize(), ca.__version__, cc, " ".join(CFLAGS)]).encode()).hexdigest()[:24]
    lib = _compile(fn.name(), key, lambda file_name: fn.generate(file_name, {"with_header": False}))
    return ca.external(fn.name(), str(lib)), str(lib)


def compiled_nlpsol(name: str, plugin: str, nlp: dict[str, ca.SX], opts: dict[str, Any]) -> tuple[ca.Function, str]:
    """``casadi.nlpsol(name, plugin, nlp, opts)`` on compiled NLP functions: (solver, library path).

    Raises:
        ConfigError: no C compiler was found, or the compile failed (with the compiler's message).
    """
    cc = c_compiler() or ""
    key = problem_key(nlp, plugin, opts, cc)
    lib = _compile(name, key, lambda file_name: ca.nlpsol(name, plugin, nlp, opts).generate_dependencies(file_name))
    run_opts = {k: v for k, v in opts.items() if k != "expand"}  # a compiled NLP has no expressions to expand
    return ca.nlpsol(name, plugin, str(lib), run_opts), str(lib)
