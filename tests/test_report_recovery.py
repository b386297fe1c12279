"""A report killed midway leaves the previous report whole, and the next run completes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

NB = '''\
# %% tags=["parameters"]
profile = "paper"
seed = 0
reports_dir = "."
data_dir = "."
n_jobs = 1
sleep_s = 0.0

# %%
import time
from pathlib import Path
from dbnlab.report import write_metrics

Path(data_dir, "started").write_text("yes")
time.sleep(sleep_s)
write_metrics("01-slow", {"slept": sleep_s}, reports_dir)
'''


def _run(nbs: Path, out: Path, data: Path, sleep_s: float) -> subprocess.Popen:
    code = (
        "import sys; from dbnlab.report import run_report; "
        f"run_report('smoke', notebooks_dir={str(nbs)!r}, out_dir={str(out)!r}, "
        f"data_dir={str(data)!r}, overrides={{'01-slow': {{'sleep_s': {sleep_s}}}}}, progress=False)"
    )
    return subprocess.Popen([sys.executable, "-c", code], start_new_session=True)


def test_killed_report_keeps_previous_and_rerun_completes(tmp_path):
    nbs = tmp_path / "notebooks"
    nbs.mkdir()
    (nbs / "01-slow.py").write_text(NB)
    out, data = tmp_path / "reports", tmp_path / "data"
    assert _run(nbs, out, data, 0.0).wait(timeout=120) == 0
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert (out / "index.html").exists()

    (data / "started").unlink()
    proc = _run(nbs, out, data, 60.0)
    deadline = time.monotonic() + 90
    while not (data / "started").exists():  # the notebook is running: kill everything
        assert time.monotonic() < deadline, "the notebook never started"
        assert proc.poll() is None, "the report ended before it could be killed"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)

    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before, "the previous report changed"
    assert list(tmp_path.glob(".reports.build-*")), "the interrupted build should be left aside"

    assert _run(nbs, out, data, 0.0).wait(timeout=120) == 0
    assert not list(tmp_path.glob(".reports.build-*")), "stale builds are cleaned up"
    assert (out / "index.html").exists() and (out / "metrics.json").exists()
