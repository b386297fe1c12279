"""Small synthetic raw logs in the schema of dbnlab.rawlog, for the feature tests."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dbnlab.rawlog import COLUMNS, PARAMETER_COLUMNS, scan_column_names

N_BEAMS = 181
ANGLE_MIN = -np.pi / 2
ANGLE_INC = np.pi / 180
RANGE_MAX = 8.0
ANGLES = ANGLE_MIN + ANGLE_INC * np.arange(N_BEAMS)


def ray_box(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Ranges ``(N_BEAMS,)`` from the origin to the inside of the box [x0, x1] x [y0, y1]
    (the robot at the origin facing +x), clipped at RANGE_MAX."""
    c, s = np.cos(ANGLES), np.sin(ANGLES)
    with np.errstate(divide="ignore", invalid="ignore"):
        cand = np.stack([
            np.where(c > 1e-12, x1 / c, np.inf),
            np.where(c < -1e-12, x0 / c, np.inf),
            np.where(s > 1e-12, y1 / s, np.inf),
            np.where(s < -1e-12, y0 / s, np.inf),
        ])
    cand = np.where(cand > 0, cand, np.inf)
    return np.minimum(cand.min(axis=0), RANGE_MAX)


def make_raw(
    n: int = 20,
    *,
    run_id: str = "train-00-000",
    rng: np.random.Generator | None = None,
    scan: np.ndarray | None = None,
    v: np.ndarray | None = None,
    w: np.ndarray | None = None,
    path: np.ndarray | None = None,
    params: dict[str, float] | None = None,
) -> pd.DataFrame:
    """A raw log of ``n`` ticks: open room scan (or ``scan``, ``(N_BEAMS,)`` or ``(n, N_BEAMS)``),
    speeds and path given or drawn from ``rng``."""
    rng = rng if rng is not None else np.random.default_rng(0)
    t = 0.4 * np.arange(n)
    if scan is None:
        base = ray_box(-2.0, 6.0, -3.0, 3.0 + 0.0)
        scan = base[None, :] + rng.normal(0, 0.015, size=(n, N_BEAMS))
    scan = np.clip(np.broadcast_to(scan, (n, N_BEAMS)), 0, RANGE_MAX).astype(np.float32)
    v = rng.uniform(0, 0.6, n) if v is None else np.asarray(v, float)
    w = rng.uniform(-0.5, 0.5, n) if w is None else np.asarray(w, float)
    path = np.linspace(10.0, 0.5, n) if path is None else np.asarray(path, float)
    params = params or {"size_growing": 0.08, "security_distance": 0.35, "max_v": 0.55,
                        "max_w": 0.9, "linearity": 1.0}
    status = np.array(["normal"] * n, dtype=object)
    status[t < 2.0] = "begin"
    cols: dict[str, object] = {
        "run_id": [run_id] * n, "t": t, "x": np.zeros(n), "y": np.zeros(n), "theta": np.zeros(n),
        "v": v, "w": w, "goal_x": np.full(n, 10.0), "goal_y": np.zeros(n), "path_remaining_m": path,
    }
    for p in PARAMETER_COLUMNS:
        cols[p] = np.full(n, float(params[p]))
    cols.update({
        "nd_situation": rng.choice(["HSGR", "HSWR", "LS1"], size=n),
        "nd_valleys": rng.integers(1, 4, size=n),
        "status": status,
        "adequacy": rng.choice(["good", "aggressive", "shy"], size=n, p=[0.7, 0.2, 0.1]),
        "event": [""] * n,
        "scan_angle_min": np.full(n, ANGLE_MIN),
        "scan_angle_increment": np.full(n, ANGLE_INC),
        "scan_range_max": np.full(n, RANGE_MAX),
    })
    df = pd.DataFrame(cols)
    assert list(df.columns) == list(COLUMNS)
    scan_df = pd.DataFrame(scan, columns=scan_column_names(N_BEAMS))
    df = pd.concat([df, scan_df], axis=1)
    df["truth_x"] = np.zeros(n)
    return df
