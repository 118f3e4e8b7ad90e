"""Import layering (STYLE rule 24), enforced by parsing imports with ast."""

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # resolve relative imports against the module's package
                pkg = path.relative_to(ROOT).with_suffix("").parts[:-1]
                base = ".".join(pkg[: len(pkg) - node.level + 1])
                yield (base + "." + node.module) if node.module else base, node.lineno
            else:
                yield node.module, node.lineno


def _files(pkg):
    return sorted((ROOT / pkg).rglob("*.py"))


def test_controlkit_never_imports_plants():
    bad = [(str(f.relative_to(ROOT)), m, ln) for f in _files("controlkit") for m, ln in _imports(f)
           if m == "plants" or m.startswith("plants.")]
    assert not bad, bad


def test_nothing_outside_benchmarks_imports_a_benchmark_script():
    """Benchmarks use the package, never the reverse: no module of the package, the plants or the tests
    imports a script of benchmarks/ (their smoke tests sit beside them, in benchmarks/test_scripts.py)."""
    scripts = {f.stem for f in (ROOT / "benchmarks").glob("*.py")}
    bad = [(str(f.relative_to(ROOT)), m, ln) for pkg in ("controlkit", "plants", "tests") for f in _files(pkg)
           for m, ln in _imports(f) if m.split(".")[0] in scripts or m.split(".")[0] == "benchmarks"]
    assert not bad, bad


def test_core_imports_nothing_else_from_controlkit_and_torch_only_in_costs():
    for f in _files("controlkit/core"):
        for m, ln in _imports(f):
            top = m.split(".")[0]
            if top == "controlkit":
                assert m.startswith("controlkit.core"), (f, m, ln)
            assert top not in ("matplotlib", "gpytorch"), (f, m, ln)
            if top == "torch":
                assert f.name == "costs.py", (f, ln)


def test_torch_only_lazily_in_core_costs():
    # The only torch import under core is inside the function that builds torch ops.
    for f in _files("controlkit/core"):
        tree = ast.parse(f.read_text())
        for node in tree.body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                assert not any(n.split(".")[0] in ("torch", "matplotlib") for n in names), f


def test_matplotlib_only_in_compare_figures():
    figures = {"plots.py", "plots_learners.py", "figure_style.py"}
    for f in _files("controlkit"):
        if f.name in figures and f.parent.name == "compare":
            continue
        for m, ln in _imports(f):
            assert m.split(".")[0] != "matplotlib", (f, ln)


def test_plants_import_only_core_from_controlkit():
    for f in _files("plants"):
        for m, ln in _imports(f):
            if m.split(".")[0] == "controlkit":
                assert m.startswith("controlkit.core"), (f, m, ln)


#: The layers above core, lowest first: a unit imports only from its own layer's units' lower layers.
#: A unit is a subpackage (``controllers``) or a top-level module (``rollout``) of controlkit.
LAYERS = [
    {"core"},
    {"sim", "data", "estimators", "metrics", "testing"},
    {"rollout", "scenarios", "models", "policies"},
    {"controllers"},
    {"compare", "__init__"},
    {"cli_common"},
    {"cli_compare"},
    {"cli"},
]
LAYER = {u: i for i, units in enumerate(LAYERS) for u in units}


def _unit(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _module(path):
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_every_unit_has_a_layer_and_imports_only_below_it():
    units = {_unit(_module(f)) for f in _files("controlkit")}
    assert units <= set(LAYER), f"give {sorted(units - set(LAYER))} a layer in LAYERS (and in docs/architecture.md)"
    bad = []
    for f in _files("controlkit"):
        src = _unit(_module(f))
        for m, ln in _imports(f):
            if m.split(".")[0] == "controlkit" and m != "controlkit":
                dst = _unit(m)
                if dst != src and LAYER[dst] >= LAYER[src]:
                    bad.append(f"{f.relative_to(ROOT)}:{ln} ({src}, layer {LAYER[src]}) imports {m} "
                               f"(layer {LAYER[dst]})")
    assert not bad, "\n".join(bad)


def _module_graph():
    """module -> the controlkit modules it imports (any import statement, TYPE_CHECKING and lazy ones too)."""
    files = {_module(f): f for f in _files("controlkit")}
    graph = {}
    for name, f in files.items():
        out = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                out |= {a.name for a in node.names if a.name in files}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    pkg = name.split(".") if f.name == "__init__.py" else name.split(".")[:-1]
                    base = ".".join(pkg[: len(pkg) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                for a in node.names:  # ``from pkg import sub`` names a module; ``from mod import x`` the module
                    out |= {f"{base}.{a.name}"} & set(files) or ({base} & set(files))
        graph[name] = out - {name}
    return graph


def test_no_import_cycles_between_modules():
    graph = _module_graph()
    state, cycle = {}, []

    def visit(v, path):
        state[v] = "open"
        for w in sorted(graph[v]):
            if state.get(w) == "open":
                cycle.append(path[path.index(w):] + [w])
            elif w not in state:
                visit(w, path + [w])
        state[v] = "done"

    for v in sorted(graph):
        if v not in state:
            visit(v, [v])
    assert not cycle, "import cycles: " + "; ".join(" -> ".join(c) for c in cycle)


def test_the_cycle_check_finds_a_cycle(tmp_path, monkeypatch):
    """The check above is not vacuous: two modules importing each other are reported."""
    pkg = tmp_path / "controlkit" / "x"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import A\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    import pytest

    with pytest.raises(AssertionError, match="controlkit.x.a -> controlkit.x.b -> controlkit.x.a"):
        test_no_import_cycles_between_modules()


#: public modules that must import without torch / gpytorch (they are used where torch is not wanted)
TORCH_FREE = ["controlkit.core", "controlkit.sim", "controlkit.rollout", "controlkit.metrics", "controlkit.estimators",
              "controlkit.scenarios", "controlkit.data", "controlkit.controllers", "controlkit.controllers.registry",
              "controlkit.controllers.mpc", "controlkit.controllers.lqr", "controlkit.controllers.energy",
              "controlkit.compare", "controlkit.cli"]
#: public modules built on torch that must not pull gpytorch in (the GP is optional to them)
GPYTORCH_FREE = ["controlkit.controllers.sampling", "controlkit.policies", "controlkit.models.casadi_torch",
                 "controlkit.models.ensemble"]


def _loaded(module, banned):
    code = f"import sys, {module}; print(sorted(m for m in {banned!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    return None if out == "[]" else f"{module} loads {out}"


def test_importing_core_loads_neither_torch_nor_matplotlib():
    from concurrent.futures import ThreadPoolExecutor

    jobs = [(m, ("torch", "gpytorch", "matplotlib", "plants")) for m in TORCH_FREE] + \
        [(m, ("gpytorch", "matplotlib", "plants")) for m in GPYTORCH_FREE]
    with ThreadPoolExecutor(4) as ex:
        loaded = [r for r in ex.map(lambda j: _loaded(*j), jobs) if r]
    assert not loaded, loaded


def _own_private_names(tree):
    """Private names a module defines itself: functions, classes, attributes it assigns, parameters."""
    names = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(n.name)
        elif isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
            names.add(n.attr)
        elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
            names.add(n.id)
    return {s for s in names if s.startswith("_")}


def _private_reads(path):
    """``x._name`` and ``from m import _name`` in ``path`` where ``_name`` is not the module's own."""
    tree = ast.parse(path.read_text())
    own = _own_private_names(tree)
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom):
            for a in n.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    yield n.lineno, f"from {n.module} import {a.name}"
        elif (isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__")
              and n.attr not in own):
            yield n.lineno, ast.unparse(n)


def test_no_module_reads_another_modules_private_names():
    bad = [f"{p.relative_to(ROOT)}:{line}: {what}" for p in _files("controlkit") for line, what in _private_reads(p)]
    assert not bad, "private names of another module (make them public or move the code):\n" + "\n".join(bad)


def test_the_private_name_check_finds_a_read(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from .a import _hidden\nclass C:\n    def f(self, o):\n        self._mine = o._theirs\n"
                 "        return self._mine\n")
    assert [w for _, w in _private_reads(f)] == ["from a import _hidden", "o._theirs"]


def test_no_library_function_is_longer_than_60_lines():
    long = []
    for p in _files("controlkit"):
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = n.body[1:] if (len(n.body) > 1 and isinstance(n.body[0], ast.Expr)
                                      and isinstance(n.body[0].value, ast.Constant)) else n.body
                lines = n.end_lineno - body[0].lineno + 1
                if lines > 60:
                    long.append(f"{p.relative_to(ROOT)}:{n.lineno} {n.name}: {lines} lines")
    assert not long, "split these functions (ruff bounds branches and statements):\n" + "\n".join(long)
