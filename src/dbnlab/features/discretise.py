"""Discretisers: continuous features -> a few ordered states (paper §2.2).

One :class:`Discretiser` per observed variable, of one of four kinds (see
:mod:`dbnlab.features.variables`):

- ``kmeans``: 1-D k-means (scikit-learn; started from the K quantile midpoints of the data,
  which in one dimension is a good and deterministic start; k-means++ with ``random_state``
  derived from the seed and the variable name when quantiles coincide) on the training values, winsorised at their 1st and 99th percentiles
  so that a handful of outliers cannot claim clusters of their own. The number of clusters K is
  chosen in 3..6 by an explained-variance elbow: the smallest K whose between-cluster share of the
  variance ``1 - inertia / total`` reaches :data:`EXPLAINED_VARIANCE` (0.9), else 6. The fit uses
  a deterministic subsample of at most :data:`SUBSAMPLE` values. States ``q0`` (lowest centre) ..
  ``q{K-1}`` (highest). A value goes to its nearest centre: the boundaries are the midpoints of
  neighbouring centres, so values beyond the training range fall in the extreme clusters.
  A variable whose training data has at most :data:`~dbnlab.features.variables.MAX_LEVELS`
  distinct values is kept as ``levels`` instead.
- ``levels``: the distinct training values are the states (named by their shortest repr, e.g.
  ``"0.06"``), a new value goes to the nearest level. The control parameters.
- ``steps``: fixed bins (``mission_achieved``: tenths of the path).
- ``categorical``: a fixed state set; an unknown value is an error.

Every discretiser has ``states`` (ordered low -> high for the numeric kinds) and, for the
numeric kinds, ``centers`` (one physical value per state: the decision layer maps a chosen
parameter state back to the value to set) and ``boundaries``. Missing values (NaN) stay missing
(code -1, NA in frames).

:class:`Discretisers` holds the 19 of a dataset with the feature window they were built with;
``to_dict()`` is what the learning stage stores in ``model.metadata["discretisers"]`` and
``Discretisers.from_json`` reads back (a dict or a JSON string).
"""

from __future__ import annotations

import json
import os
import warnings
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.errors import DataError
from dbnlab.features import variables as V
from dbnlab.fileio import loads_json

FORMAT = "dbnlab-discretisers/1"
K_RANGE: tuple[int, int] = (3, 6)
"""Smallest and largest number of k-means clusters."""

EXPLAINED_VARIANCE: float = 0.9
"""Elbow criterion: the smallest K whose clusters explain this share of the variance."""

SUBSAMPLE: int = 5000
"""At most this many training values are clustered (a seeded subsample)."""

WINSOR: tuple[float, float] = (1.0, 99.0)
"""Percentiles at which training values are clipped before clustering."""

KINDS = ("kmeans", "levels", "steps", "categorical")


def _level_name(x: float) -> str:
    if float(x).is_integer():
        return str(int(x))
    return repr(float(x))


def _seed_for(seed: int, name: str) -> int:
    return int(np.random.SeedSequence([int(seed), zlib.crc32(name.encode())]).generate_state(1)[0])


class Discretiser:
    """States of one variable (see the module docstring).

    Attributes
    ----------
    name, kind
    states
        Ordered state names.
    centers
        ``(K,)`` representative value of each state (numeric kinds), else ``None``.
    boundaries
        ``(K-1,)`` increasing cut points: state k holds ``boundaries[k-1] <= x < boundaries[k]``
        (numeric kinds), else ``None``.
    criterion
        How K was chosen: ``{"k": [...], "explained_variance": [...], "rule": ...}`` for k-means.
    """

    def __init__(
        self,
        name: str,
        kind: str,
        states: tuple[str, ...] | list[str],
        centers: Any = None,
        boundaries: Any = None,
        criterion: Mapping[str, Any] | None = None,
    ) -> None:
        if kind not in KINDS:
            raise DataError(f"discretiser of {name!r}: unknown kind {kind!r}; known {list(KINDS)}")
        self.name = str(name)
        self.kind = kind
        self.states = tuple(str(s) for s in states)
        if not self.states:
            raise DataError(f"discretiser of {name!r} has no states")
        self.centers = None if centers is None else np.asarray(centers, dtype=float)
        self.boundaries = None if boundaries is None else np.asarray(boundaries, dtype=float)
        if kind != "categorical":
            if self.centers is None or self.boundaries is None:
                raise DataError(f"discretiser of {name!r} ({kind}) needs centers and boundaries")
            if len(self.centers) != len(self.states) or len(self.boundaries) != len(self.states) - 1:
                raise DataError(
                    f"discretiser of {name!r}: {len(self.states)} states, {len(self.centers)} "
                    f"centers, {len(self.boundaries)} boundaries"
                )
            for label, arr in (("centers", self.centers), ("boundaries", self.boundaries)):
                if not np.all(np.isfinite(arr)):
                    raise DataError(f"discretiser of {name!r}: {label} {arr.tolist()} are not all finite")
            if np.any(np.diff(self.boundaries) <= 0):
                raise DataError(f"discretiser of {name!r}: boundaries not increasing")
        self.criterion = dict(criterion or {})
        self.dtype = pd.CategoricalDtype(list(self.states), ordered=True)
        """The ordered categorical dtype of the discrete column (built once: building it checks
        the states, which costs more than discretising a few rows)."""

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(cls, name: str, values: Any, *, seed: int, kind: str | None = None) -> Discretiser:
        """Fit the discretiser of navigation variable ``name`` (kind from
        :mod:`dbnlab.features.variables` unless given) on training ``values``."""
        from sklearn.cluster import KMeans
        from sklearn.exceptions import ConvergenceWarning
        from threadpoolctl import threadpool_limits

        spec = V.BY_NAME.get(name)
        kind = kind or (spec.kind if spec is not None else "kmeans")
        if kind == "categorical":
            if spec is None or not spec.states:
                raise DataError(f"categorical variable {name!r} needs a fixed state set")
            return cls(name, "categorical", spec.states)
        if kind == "steps":
            edges = np.asarray(V.MISSION_STEPS, dtype=float)
            full = np.r_[0.0, edges, 1.0]
            return cls(name, "steps", V.MISSION_STATES, (full[:-1] + full[1:]) / 2, edges)
        x = np.asarray(pd.to_numeric(pd.Series(values), errors="coerce"), dtype=float)
        x = x[np.isfinite(x)]
        if x.size == 0:
            raise DataError(f"variable {name!r}: no finite training value to fit a discretiser on")
        distinct = np.unique(x)
        if kind == "levels" or distinct.size <= V.MAX_LEVELS:
            if distinct.size > V.MAX_LEVELS:
                raise DataError(
                    f"variable {name!r} has {distinct.size} distinct values; levels keep at most "
                    f"{V.MAX_LEVELS} (values {distinct[:8].tolist()} ...)"
                )
            names = [_level_name(d) for d in distinct]
            return cls(name, "levels", names, distinct, (distinct[:-1] + distinct[1:]) / 2,
                       {"rule": f"at most {V.MAX_LEVELS} distinct values: kept as states"})
        rng = np.random.default_rng(_seed_for(seed, name))
        sample = x if x.size <= SUBSAMPLE else np.sort(rng.choice(x, size=SUBSAMPLE, replace=False))
        lo, hi = np.percentile(sample, WINSOR)
        sample = np.clip(sample, lo, hi)[:, None]
        total = float(((sample - sample.mean()) ** 2).sum())
        ks, explained, fits = [], [], []
        for k in range(K_RANGE[0], K_RANGE[1] + 1):
            if np.unique(sample).size < k:
                break
            init = np.quantile(sample[:, 0], (np.arange(k) + 0.5) / k)[:, None]
            if np.unique(init).size < k:
                init = "k-means++"
            # one thread: OpenMP on a few thousand 1-D points is 30x slower on a busy machine;
            # values too close to separate give fewer distinct centres than k, which sklearn
            # warns of and the np.unique below merges
            with threadpool_limits(1), warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                km = KMeans(n_clusters=k, init=init, n_init=1 if not isinstance(init, str) else 4,
                            random_state=_seed_for(seed, name) % (2**31)).fit(sample)
            ks.append(k)
            explained.append(1.0 - float(km.inertia_) / total if total > 0 else 1.0)
            fits.append(np.sort(km.cluster_centers_[:, 0]))
        if not ks:  # winsorising left fewer distinct values than K_RANGE[0]
            centers = np.unique(sample)
        else:
            pick = next((i for i, e in enumerate(explained) if e >= EXPLAINED_VARIANCE), len(ks) - 1)
            centers = fits[pick]
        centers = np.unique(centers)
        states = [f"q{i}" for i in range(len(centers))]
        crit = {
            "rule": f"smallest K in {K_RANGE[0]}..{K_RANGE[1]} explaining >= {EXPLAINED_VARIANCE} "
                    "of the variance (else the largest)",
            "k": ks,
            "explained_variance": [round(e, 6) for e in explained],
            "n_train": int(x.size),
            "winsor": [float(lo), float(hi)],
        }
        return cls(name, "kmeans", states, centers, (centers[:-1] + centers[1:]) / 2, crit)

    # ------------------------------------------------------------------ applying
    @property
    def cardinality(self) -> int:
        return len(self.states)

    def codes(self, values: Any) -> np.ndarray:
        """State indices ``(N,)`` int64 of ``values``, -1 where missing."""
        if self.kind == "categorical":
            s = pd.Series(values)
            if isinstance(s.dtype, pd.CategoricalDtype) and tuple(map(str, s.cat.categories)) == self.states:
                return s.cat.codes.to_numpy(dtype=np.int64)
            codes, uniques = pd.factorize(s.astype(object).where(s.notna(), None), use_na_sentinel=True)
            lookup = {st: i for i, st in enumerate(self.states)}
            table = np.empty(len(uniques) + 1, dtype=np.int64)
            table[-1] = -1
            for k, val in enumerate(uniques):
                code = lookup.get(str(val))
                if code is None:
                    i = int(np.flatnonzero(codes == k)[0])
                    raise DataError(
                        f"variable {self.name!r}: value {val!r} at position {i} is not a state "
                        f"(states {list(self.states)})"
                    )
                table[k] = code
            return table[codes]
        if isinstance(values, np.ndarray) and values.dtype.kind == "f":
            x = values.astype(float, copy=False)
        else:
            x = np.asarray(pd.to_numeric(pd.Series(values), errors="coerce"), dtype=float)
        out = np.searchsorted(self.boundaries, x, side="right").astype(np.int64)
        return np.where(np.isfinite(x), out, -1)

    def transform(self, values: Any) -> pd.Categorical:
        """Values as an ordered categorical over :attr:`states` (NA where missing)."""
        return pd.Categorical.from_codes(self.codes(values), dtype=self.dtype)

    def value_of(self, state: str | int) -> float:
        """The center of a state (by name or index): the physical value it stands for."""
        if self.centers is None:
            raise DataError(f"variable {self.name!r} is categorical: its states have no value")
        if isinstance(state, (int, np.integer)):
            return float(self.centers[int(state)])
        try:
            return float(self.centers[self.states.index(str(state))])
        except ValueError:
            raise DataError(f"variable {self.name!r} has no state {state!r} (states {list(self.states)})") from None

    def describe(self) -> list[dict[str, Any]]:
        """One row per state: name, center, interval ``[low, high)``."""
        rows = []
        for i, s in enumerate(self.states):
            row: dict[str, Any] = {"variable": self.name, "kind": self.kind, "state": s}
            if self.centers is not None:
                row["center"] = float(self.centers[i])
                row["low"] = float(self.boundaries[i - 1]) if i > 0 else -np.inf
                row["high"] = float(self.boundaries[i]) if i < len(self.boundaries) else np.inf
            rows.append(row)
        return rows

    def label(self, state: str) -> str:
        """``state`` with the values it stands for, for a reader: a ``kmeans`` state gets its
        interval in the feature's unit (``"q0 (< 0.41 m)"``, ``"q1 (0.41 to 0.70 m)"``,
        ``"q3 (>= 1.01 m)"``); the states of the other kinds already name their values and are
        returned as they are (an unknown state too)."""
        if self.kind != "kmeans" or state not in self.states:
            return state
        var = V.BY_NAME.get(self.name)
        unit = f" {var.unit}" if var is not None and var.unit not in ("", "1") else ""
        i, b = self.states.index(state), [f"{float(x):.3g}" for x in self.boundaries]
        if not b:
            return state
        span = (f"< {b[0]}" if i == 0 else f">= {b[-1]}" if i == len(b) else f"{b[i - 1]} to {b[i]}")
        return f"{state} ({span}{unit})"

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "kind": self.kind, "states": list(self.states)}
        if self.centers is not None:
            d["centers"] = [float(c) for c in self.centers]
            d["boundaries"] = [float(b) for b in self.boundaries]
        if self.criterion:
            d["criterion"] = self.criterion
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Discretiser:
        if not isinstance(d, Mapping):
            raise DataError(f"a discretiser must be a JSON object, got {type(d).__name__}")
        try:
            return cls(d["name"], d["kind"], d["states"], d.get("centers"), d.get("boundaries"),
                       d.get("criterion"))
        except KeyError as err:
            raise DataError(f"discretiser JSON lacks the field {err.args[0]!r}") from None
        except (TypeError, ValueError) as err:
            raise DataError(f"discretiser of {d.get('name')!r}: unusable field ({err})") from None

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, data: str | Mapping[str, Any]) -> Discretiser:
        """From :meth:`to_dict` output or its JSON text."""
        if isinstance(data, str):
            try:
                data = loads_json(data)
            except json.JSONDecodeError as err:
                raise DataError(f"discretiser: not JSON ({err})") from None
        return cls.from_dict(data)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Discretiser) and self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        return f"Discretiser({self.name!r}, {self.kind}, states={list(self.states)})"


MAX_WINDOW = 250
"""Longest feature window, in ticks (100 s: longer than any navigation's useful history)."""


class Discretisers(Mapping[str, Discretiser]):
    """The discretisers of the navigation variables and the feature window they go with."""

    def __init__(self, discretisers: Mapping[str, Discretiser], *, window: int, seed: int | None = None) -> None:
        if isinstance(window, bool) or not isinstance(window, int | np.integer) or not 1 <= window <= MAX_WINDOW:
            raise DataError(f"discretisers: window must be a whole number of ticks in 1..{MAX_WINDOW}, "
                            f"got {window!r}")
        unknown = sorted(set(discretisers) - set(V.BY_NAME))
        if unknown:
            raise DataError(f"discretisers: unknown variable(s) {unknown}; the navigation variables are "
                            f"{list(V.BY_NAME)}")
        self._d = dict(discretisers)
        self.window = int(window)
        self.seed = seed

    @classmethod
    def fit(cls, features: pd.DataFrame, *, seed: int, window: int,
            variables: tuple[str, ...] = V.OBSERVED) -> Discretisers:
        """Fit one discretiser per variable on training ``features``
        (:func:`dbnlab.features.extract.compute_features` output)."""
        missing = [v for v in variables if v not in features.columns]
        if missing:
            raise DataError(f"features lack column(s) {missing}")
        return cls({v: Discretiser.fit(v, features[v], seed=seed) for v in variables},
                   window=window, seed=seed)

    def __getitem__(self, name: str) -> Discretiser:
        try:
            return self._d[name]
        except KeyError:
            raise DataError(f"no discretiser for variable {name!r}; have {list(self._d)}") from None

    def get(self, name: str, default: Any = None) -> Any:
        return self._d.get(name, default)

    def __contains__(self, name: object) -> bool:
        return name in self._d

    def __iter__(self) -> Iterator[str]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    @property
    def states(self) -> dict[str, tuple[str, ...]]:
        return {n: d.states for n, d in self._d.items()}

    @property
    def cardinalities(self) -> dict[str, int]:
        return {n: d.cardinality for n, d in self._d.items()}

    def transform(self, features: pd.DataFrame) -> pd.DataFrame:
        """Discrete rows: ``run`` then one ordered categorical column per variable."""
        missing = [v for v in self._d if v not in features.columns]
        if missing:
            raise DataError(f"features lack column(s) {missing}")
        cols: dict[str, Any] = {}
        if "run" in features.columns:
            cols["run"] = features["run"].astype(str).to_numpy()
        for name, d in self._d.items():
            cols[name] = d.transform(features[name].to_numpy() if d.kind != "categorical" else features[name])
        return pd.DataFrame(cols, index=features.index)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "window": self.window,
            "seed": self.seed,
            "variables": [d.to_dict() for d in self._d.values()],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, data: str | Mapping[str, Any]) -> Discretisers:
        """From :meth:`to_dict` output or its JSON text (e.g. ``model.metadata["discretisers"]``)."""
        if isinstance(data, str):
            try:
                data = loads_json(data)
            except json.JSONDecodeError as err:
                raise DataError(f"discretisers: not JSON ({err})") from None
        if not isinstance(data, Mapping) or data.get("format") != FORMAT:
            got = data.get("format") if isinstance(data, Mapping) else type(data).__name__
            raise DataError(f"discretisers: expected format {FORMAT!r}, got {got!r}")
        for key in ("variables", "window"):
            if key not in data:
                raise DataError(f"discretisers: missing field {key!r}")
        if not isinstance(data["variables"], list):
            raise DataError(f"discretisers: 'variables' must be a list, got {type(data['variables']).__name__}")
        items = [Discretiser.from_dict(d) for d in data["variables"]]
        names = [d.name for d in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise DataError(f"discretisers: variable(s) {dup} listed more than once")
        return cls({d.name: d for d in items}, window=data["window"], seed=data.get("seed"))

    from_dict = from_json

    @classmethod
    def of_model(cls, model: Any, where: str = "the model") -> Discretisers:
        """The discretisers a learned model carries (``model.metadata["discretisers"]``), which
        turn raw logs into its observations; :class:`ModelError` naming ``where`` (the model
        file) when they are missing or unusable, lack one of the model's observed variables, or
        give a variable other states than the model's."""
        from dbnlab.errors import ModelError

        meta = model.metadata.get("discretisers")
        if not meta:
            raise ModelError(f"{where}: the model has no discretisers (metadata['discretisers']), so it cannot read raw "
                             "logs (learn it with `dbnlab learn` on a `dbnlab dataset` folder)")
        try:
            discretisers = cls.from_json(meta)
        except DataError as err:
            raise ModelError(f"{where}: metadata['discretisers'] unusable ({err})") from None
        observed = [n for n in model.names if n not in set(model.hidden)]
        missing = [n for n in observed if n not in discretisers]
        if missing:
            raise ModelError(f"{where}: metadata['discretisers'] has no discretiser for the model's "
                             f"variable(s) {missing}")
        for name in observed:
            if tuple(discretisers[name].states) != tuple(model.states(name)):
                raise ModelError(f"{where}: the discretiser of {name!r} gives the states "
                                 f"{list(discretisers[name].states)}, the model has {list(model.states(name))}")
        return discretisers

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_json` atomically."""
        from dbnlab.fileio import atomic_write_text

        return atomic_write_text(path, self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Discretisers:
        path = Path(path)
        if not path.exists():
            raise DataError(f"{path}: no discretisers file")
        try:
            return cls.from_json(path.read_text(encoding="utf-8"))
        except DataError as err:
            raise DataError(f"{path}: {err}") from None

    def describe(self) -> pd.DataFrame:
        """One row per (variable, state): kind, center, interval."""
        return pd.DataFrame([row for d in self._d.values() for row in d.describe()])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Discretisers) and self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        return f"Discretisers(window={self.window}, {self.cardinalities})"
