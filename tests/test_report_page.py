"""The HTML report as a person sees it: rendered by headless Chromium, no console errors, every image loads."""

import json
import shutil
import subprocess

import pytest

from controlkit.compare import ControllerSpec, Results, compare
from controlkit.compare.report import key_table, write_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# appended to a copy of the page: record errors, then write what loaded into the title for --dump-dom to show
PROBE = """<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message || e.target.src || e.type)), true);
const _ce = console.error; console.error = (...a) => { window.__errors.push(a.join(' ')); _ce(...a); };
window.addEventListener('load', () => {
  const imgs = [...document.images];
  document.title = 'PROBE' + JSON.stringify({images: imgs.length,
    broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.getAttribute('src')),
    errors: window.__errors, tables: document.querySelectorAll('table').length,
    best: document.querySelectorAll('td.best').length, details: document.querySelectorAll('details').length});
});
</script>"""


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep")
    res = compare(["qube/balance", "mcpilco-cartpole/balance"],
                  ["lqr", "zero", ControllerSpec(name="lqr-dear", kind="lqr", settings={"r": 10.0})],
                  seeds=[100, 101, 102], progress=False)
    res.save(out)
    write_report(Results.load(out), out, title="report test")
    return out, res


def test_the_key_table_marks_the_best_and_reads_success_as_k_of_n(report):
    _, res = report
    text, best = key_table(res, "qube/balance")
    assert list(text.index) == ["lqr", "zero", "lqr-dear"]
    assert text.loc["zero", "success"] == "0/3" and text.loc["lqr", "success"] == "3/3"
    cost = res.table("total_cost").loc["qube/balance"]
    assert best["cost"].sum() == 1 and best.loc[cost.idxmin(), "cost"]
    assert "compute per call [ms]" in text.columns  # seconds shown in milliseconds


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_the_page_renders_with_every_image_and_no_console_error(report, tmp_path):
    out, _ = report
    page = (out / "report.html").read_text()
    assert page.index("seeds: 100..102") < page.index("<h2>qube/balance</h2>")  # provenance first
    probe = out / "probe.html"
    probe.write_text(page.replace("</body>", PROBE + "</body>"))
    dom = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'u'}", "--virtual-time-budget=10000",
                          "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120).stdout
    found = json.loads(dom.split("<title>PROBE", 1)[1].split("</title>", 1)[0].replace("&quot;", '"'))
    assert found["errors"] == [] and found["broken"] == [], found
    assert found["images"] >= 2 + 3 and found["tables"] >= 2 and found["best"] >= 2 and found["details"] == 1
    shot = tmp_path / "report.png"
    subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'v'}", "--window-size=1400,1800",
                    f"--screenshot={shot}", (out / "report.html").as_uri()], capture_output=True, timeout=120)
    assert shot.stat().st_size > 50_000  # a rendered page with figures, not a blank one
