"""Progress output in a log: plain lines at every tenth, no carriage-return frames; tqdm on a terminal."""

import io
import os
import pty
import subprocess
import sys

from controlkit.core.progress import PlainProgress, progress


def test_a_log_gets_one_plain_line_per_tenth_and_no_frames():
    buf = io.StringIO()
    bar = progress(total=440, desc="compare", unit="cell", stream=buf)
    assert isinstance(bar, PlainProgress)
    for _ in range(440):
        bar.set_postfix_str("qube · lqr")
        bar.update(1)
    bar.close()
    out = buf.getvalue()
    assert "\r" not in out
    lines = out.splitlines()
    assert len(lines) == 10 and lines[-1].startswith("compare: 440/440 cell (100 %)") and "qube · lqr" in lines[-1]
    assert [ln.split()[1] for ln in lines[:3]] == ["44/440", "88/440", "132/440"]


def test_an_interrupted_or_iterated_count_still_ends_with_a_line_and_transient_bars_stay_silent():
    buf = io.StringIO()
    with progress(total=100, desc="x", stream=buf) as bar:
        bar.update(5)
    assert buf.getvalue().splitlines() == [buf.getvalue().splitlines()[0]] and "5/100" in buf.getvalue()
    buf = io.StringIO()
    assert list(progress(range(7), desc="trials", stream=buf)) == list(range(7))
    assert buf.getvalue().splitlines()[-1].startswith("trials: 7/7")
    quiet = io.StringIO()
    for _ in progress(range(50), leave=False, stream=quiet):
        pass
    assert quiet.getvalue() == ""


def test_a_terminal_gets_tqdm():
    master, slave = pty.openpty()
    code = ("import sys; from controlkit.core.progress import progress; "
            "b = progress(total=3, desc='t'); print(type(b).__name__, file=sys.stdout); b.close()")
    out = subprocess.run([sys.executable, "-c", code], stderr=slave, stdout=subprocess.PIPE, text=True, check=True)
    os.close(slave)
    os.close(master)
    assert out.stdout.strip() == "tqdm"


def test_compare_into_a_log_leaves_plain_lines_and_clean_tables(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 3\nscenarios = ["qube/balance"]\ncontrollers = ["lqr", "zero"]\n')
    out = subprocess.run([sys.executable, "-m", "controlkit.cli", "compare", str(cfg), "--out", str(tmp_path / "o"),
                          "--no-figures"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "\r" not in out.stderr and "\r" not in out.stdout
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("compare:")]
    assert 1 <= len(lines) <= 6 and lines[-1].startswith("compare: 6/6 cell (100 %)")  # 6 cells: one line a cell
    assert "success" in out.stdout and "compare:" not in out.stdout
