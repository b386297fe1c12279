"""Shared fixtures of the feature tests: a tiny synthetic ``dbnlab simulate`` folder."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from rawfactory import make_raw

from dbnlab.rawlog import write_raw_log, write_runs_table

LEVELS = {"size_growing": (0.0, 0.08, 0.16, 0.25), "security_distance": (0.15, 0.35, 0.6),
          "max_v": (0.3, 0.55, 0.9, 1.2), "max_w": (0.5, 0.9, 1.4), "linearity": (0.5, 1.0, 2.5)}
"""Parameter levels the runs draw from: levels of dbnlab.navigation.params.PARAMETERS (the raw
logs hold no other values), not all of them for the security distance."""


def _random_run(run_id: str, n: int, rng: np.random.Generator) -> pd.DataFrame:
    parts = []
    for k0 in range(0, n, 10):  # a parameter change every 4 s
        params = {p: float(rng.choice(lv)) for p, lv in LEVELS.items()}
        m = min(10, n - k0)
        parts.append(make_raw(m, rng=rng, params=params, run_id=run_id))
    raw = pd.concat(parts, ignore_index=True)
    raw["t"] = 0.4 * np.arange(n)
    raw["path_remaining_m"] = np.linspace(8.0, 0.2, n) + rng.normal(0, 0.05, n).clip(0)
    raw["status"] = np.where(raw["t"] < 2.0, "begin", "normal")
    raw.loc[n - 1, "status"] = "end" if rng.random() < 0.6 else "fail"
    return raw


@pytest.fixture(scope="module")
def raw_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    rng = np.random.default_rng(42)
    rows = []
    for i, n in enumerate([40, 25, 3, 1, 33, 18]):
        rid = f"train-{i % 2:02d}-{i:03d}"
        raw = _random_run(rid, n, rng)
        write_raw_log(raw, root / "raw" / f"{rid}.parquet")
        rows.append({"map": f"train-{i % 2:02d}", "run": i, "run_id": rid, "seed": 42, "schedule": "random",
                     "status": raw["status"].iloc[-1], "fail_cause": "" if raw["status"].iloc[-1] == "end" else "timeout",
                     "duration_s": 0.4 * n, "path_length_m": 1.0, "n_rows": n, "aggressive_pct": 0.0,
                     "shy_pct": 0.0, "good_pct": 100.0, "n_param_changes": 1, "min_person_distance_m": np.nan})
    write_runs_table(pd.DataFrame(rows), root / "runs.csv")
    return root


