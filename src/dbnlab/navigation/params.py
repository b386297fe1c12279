"""The five ND controller parameters, their levels, and the hand-tuned set.

Every parameter takes one of a few levels (physical units). The random schedule draws uniformly
among all :data:`N_COMBINATIONS` combinations; schedules that return other values are snapped to the
nearest level, so a raw log never holds a value off the levels (the features stage keeps a column
with at most six distinct values as states).

=====================  ======  =============================================================
parameter              unit    where it acts
=====================  ======  =============================================================
``size_growing``       m       inflation of the robot radius R = 0.27 + size_growing: gap
                               threshold, passability of regions, clearances
``security_distance``  m       low-safety threshold (LS1/LS2) and speed scaling clearance / ds
``max_v``              m/s     cap on the linear speed reference
``max_w``              rad/s   cap on the angular speed reference
``linearity``          1       exponent k of the motion generator v = v_max c cos(err)^k
=====================  ======  =============================================================

:data:`HAND_TUNED` was chosen on the train maps only, in two stages (``python -m
dbnlab.navigation.evaluate sweep`` then ``tune``, see ``docs/sweep.md``): the sweep of all
combinations; then the 24 fastest combinations with 100 % sweep success run 3 more times on
every train map with new seeds; the set with the highest success there, the fastest among
equals.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping

import numpy as np

from dbnlab.errors import ParameterError

ROBOT_RADIUS_M = 0.27
"""Radius of the simulated B21R (m)."""

PARAMETERS: dict[str, tuple[float, ...]] = {
    "size_growing": (0.0, 0.08, 0.16, 0.25),
    "security_distance": (0.05, 0.15, 0.35, 0.6),
    "max_v": (0.3, 0.55, 0.9, 1.2),
    "max_w": (0.5, 0.9, 1.4),
    "linearity": (0.5, 1.0, 2.5),
}
"""Levels of each parameter, increasing, in physical units. The extremes are meant to fail
somewhere: size growing 0.25 m closes doors narrower than 1.04 m and most clutter gaps, a
security distance of 0.05 m and 1.2 m/s give e-stops; the random schedule draws them as often
as the others (the paper's random behaviour failed 60 % of its runs)."""

PARAMETER_NAMES: tuple[str, ...] = tuple(PARAMETERS)
"""The five parameter names in log-column order."""

UNITS: dict[str, str] = {
    "size_growing": "m",
    "security_distance": "m",
    "max_v": "m/s",
    "max_w": "rad/s",
    "linearity": "1",
}

N_COMBINATIONS: int = int(np.prod([len(v) for v in PARAMETERS.values()]))

HAND_TUNED: dict[str, float] = {
    "size_growing": 0.0,
    "security_distance": 0.15,
    "max_v": 0.55,
    "max_w": 1.4,
    "linearity": 2.5,
}
"""The static hand-tuned set (tuned on the train maps only, see the module docstring)."""


def all_combinations() -> np.ndarray:
    """Every parameter combination, shape ``(N_COMBINATIONS, 5)``, columns in
    :data:`PARAMETER_NAMES` order, rows in lexicographic order of the level indices."""
    return np.array(list(itertools.product(*PARAMETERS.values())), dtype=float)


def combination(index: int) -> dict[str, float]:
    """The combination number ``index`` of :func:`all_combinations` as a dict."""
    if not 0 <= index < N_COMBINATIONS:
        raise ParameterError(f"parameter combination index {index} outside 0..{N_COMBINATIONS - 1}")
    row = all_combinations()[index]
    return {name: float(value) for name, value in zip(PARAMETER_NAMES, row)}


def snap(params: Mapping[str, float], *, where: str = "schedule") -> dict[str, float]:
    """The nearest level of each of the five parameters.

    Raises :class:`ParameterError` when a parameter is missing, unknown or not finite.
    """
    unknown = set(params) - set(PARAMETERS)
    if unknown:
        raise ParameterError(f"{where}: unknown parameter(s) {sorted(unknown)}; known: {list(PARAMETERS)}")
    out: dict[str, float] = {}
    for name, levels in PARAMETERS.items():
        if name not in params:
            raise ParameterError(f"{where}: parameter {name!r} missing")
        value = float(params[name])
        if not np.isfinite(value):
            raise ParameterError(f"{where}: parameter {name!r} is {value}")
        lv = np.asarray(levels)
        out[name] = float(lv[int(np.argmin(np.abs(lv - value)))])
    return out


def _within_levels(raw: Mapping[str, float], where: str) -> Mapping[str, float]:
    """``raw`` unchanged, or :class:`ParameterError` for a value outside its levels' range (a
    typo such as size_growing=9 would otherwise snap silently to the largest level)."""
    for name, value in raw.items():
        lv = PARAMETERS.get(name)
        if lv is not None and np.isfinite(value) and not lv[0] - 1e-9 <= value <= lv[-1] + 1e-9:
            raise ParameterError(f"{where}: {name}={value:g} outside its levels [{lv[0]:g}, {lv[-1]:g}]")
    return raw


def parse_static(text: str) -> dict[str, float]:
    """Parse ``"v1,v2,v3,v4,v5"`` (values in :data:`PARAMETER_NAMES` order) or
    ``"name=value,..."`` into a snapped parameter set."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if all("=" in p for p in parts):
        raw: dict[str, float] = {}
        for p in parts:
            key, _, val = p.partition("=")
            try:
                raw[key.strip()] = float(val)
            except ValueError:
                raise ParameterError(f"static schedule: {key.strip()}={val!r} is not a number") from None
        return snap(_within_levels(raw, "static schedule"), where="static schedule")
    if len(parts) != len(PARAMETER_NAMES):
        raise ParameterError(
            f"static schedule {text!r}: expected {len(PARAMETER_NAMES)} values "
            f"({', '.join(PARAMETER_NAMES)}), got {len(parts)}"
        )
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(f"static schedule {text!r}: values must be numbers") from None
    return snap(_within_levels(dict(zip(PARAMETER_NAMES, values)), f"static schedule {text!r}"),
                where="static schedule")
