"""README.md's Python examples run as written, top to bottom, in one namespace."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) >= 4  # the tour, a plant, a task and scenario, a controller
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "readme"}
    for i, src in enumerate(blocks):
        exec(compile(src, f"README.md python block {i + 1}", "exec"), ns)
    assert ns["res"].table("success").loc["pendulum/balance"].to_dict() == {"lqr": 1.0, "nmpc": 1.0, "my-pd": 1.0}


def test_docs_toml_examples_are_valid_configs():
    import tomllib

    from controlkit.compare.config import parse_config

    blocks = [b for p in sorted((ROOT / "docs").glob("*.md"))
              for b in re.findall(r"```toml\n(.*?)```", p.read_text(), re.S)]
    assert blocks
    for b in blocks:
        assert parse_config(tomllib.loads(b)).controllers


def test_docs_links_point_at_files():
    """Every relative link of README.md and docs/*.md names a file of the repository."""
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", page.read_text()):
            assert (page.parent / target).exists(), f"{page.name}: {target}"
