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


def test_matplotlib_only_in_compare_plots():
    for f in _files("controlkit"):
        if f.name == "plots.py" and f.parent.name == "compare":
            continue
        for m, ln in _imports(f):
            assert m.split(".")[0] != "matplotlib", (f, ln)


def test_plants_import_only_core_from_controlkit():
    for f in _files("plants"):
        for m, ln in _imports(f):
            if m.split(".")[0] == "controlkit":
                assert m.startswith("controlkit.core"), (f, m, ln)


def test_importing_core_loads_neither_torch_nor_matplotlib():
    code = "import sys, controlkit.core, controlkit.sim, controlkit.rollout, controlkit.controllers; " \
           "print(sorted(m for m in ('torch', 'matplotlib', 'plants', 'gpytorch') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
