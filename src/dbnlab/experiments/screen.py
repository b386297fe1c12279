"""Where one-step prediction can beat persistence at all: a screen of single extra parents.

Same-as-before is beaten only where, in some identifiable context, a change is more likely than
no change. :func:`parent_screen` asks the data directly, with no hidden variable and no EM: for
every target variable ``x`` it predicts ``x[t]`` by cross-validated counting -- the most frequent
value of ``x[t]`` among the training rows with the same context -- from

- ``x[t-1]`` alone (the persistence a counting model learns: it differs from same-as-before only
  where a change is the most frequent outcome), and
- ``x[t-1]`` with one more parent: every other observed variable at ``t-1`` and every root (the
  controller parameters) at ``t``.

The folds are over runs (:func:`dbnlab.experiments.crossval.make_folds`); a context never seen in
training falls back to ``x[t-1]``. A variable whose best extra parent does not beat
same-as-before carries, in this data, no single-link information about its next change: a model
can beat persistence there only through longer memory (its hidden variables), and the table says
where that would have to happen. The screen also motivates the direct links of the
``cause-links`` structure (:mod:`dbnlab.features.structure`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from dbnlab.errors import DataError
from dbnlab.experiments.crossval import make_folds, run_labels
from dbnlab.model.data import MISSING, RUN_COLUMN, encode, previous_codes
from dbnlab.model.dbn import DBN


def _context_keys(columns: Sequence[np.ndarray]) -> np.ndarray:
    """One integer per row for the tuple of codes in ``columns`` (each ``(T,)``, ``-1``
    allowed)."""
    key = np.zeros(len(columns[0]), dtype=np.int64)
    for c in columns:
        key = key * (int(c.max(initial=0)) + 2) + (c.astype(np.int64) + 1)
    return key


def _counting_correct(y: np.ndarray, contexts: Sequence[np.ndarray], fallback: np.ndarray,
                      train: np.ndarray, test: np.ndarray) -> np.ndarray:
    """``(n_test,)`` bool: the training argmax of ``y`` per context, right on the test rows."""
    key = _context_keys(contexts)
    uk, inv = np.unique(np.concatenate([key[train], key[test]]), return_inverse=True)
    n_train = int(train.sum())
    k = int(y.max(initial=0)) + 1
    counts = np.zeros((len(uk), k), dtype=np.int64)
    np.add.at(counts, (inv[:n_train], y[train]), 1)
    seen = counts.sum(axis=1) > 0
    best = counts.argmax(axis=1)
    t_inv = inv[n_train:]
    pred = np.where(seen[t_inv], best[t_inv], fallback[test])
    return pred == y[test]


def parent_screen(data: pd.DataFrame, model: DBN, *, n_folds: int = 5, seed: int = 0,
                  top: int = 3) -> pd.DataFrame:
    """Cross-validated counting accuracy (%) of each target from its previous value and one
    extra parent (see the module docstring).

    ``model`` gives the variables, their states and which are roots (its CPDs are not used).
    Returns one row per target variable (non-root observed, model order): ``variable``,
    ``same_as_before_pct``, ``own_previous_pct``, and for the ``top`` best extra parents
    ``parent_<i>`` (``"name[t-1]"`` or ``"name[t]"``) and ``parent_<i>_pct``; ``gain`` is the
    best accuracy minus same-as-before, in points. Steps whose value or previous value is
    missing, and the first step of each run, are not scored.
    """
    if RUN_COLUMN not in data.columns:
        raise DataError(f"the parent screen needs a {RUN_COLUMN!r} column (folds are over runs)")
    missing = [n for n in model.observed if n not in data.columns]
    if missing:
        raise DataError(f"the data has no column(s) {missing} for observed variables of the model")
    runs = data[RUN_COLUMN].to_numpy()
    enc = encode(model, data[[RUN_COLUMN, *model.observed]])
    codes = {n: enc.values[:, model.names.index(n)] for n in model.observed}
    starts = enc.starts
    prev = {n: previous_codes(c, starts) for n, c in codes.items()}
    labels = run_labels(data)
    fold_of = {}
    for k, f in enumerate(make_folds(labels, n_folds, seed=seed)):
        fold_of.update(dict.fromkeys(f.tolist(), k))
    fold = np.array([fold_of[r] for r in runs.tolist()], dtype=np.int64)
    roots = set(model.roots)
    targets = [n for n in model.observed if n not in roots]
    rows = []
    for x in targets:
        y = codes[x]
        scored = (y != MISSING) & (prev[x] != MISSING)
        sab = 100.0 * float(np.mean(y[scored] == prev[x][scored])) if scored.any() else np.nan
        others = [(f"{z}[t]", codes[z]) if z in roots else (f"{z}[t-1]", prev[z])
                  for z in model.observed if z != x]
        hits = dict.fromkeys(["own", *(name for name, _ in others)], 0)
        n = 0
        for k in range(n_folds):
            train = scored & (fold != k)
            test = scored & (fold == k)
            if not test.any():
                continue
            n += int(test.sum())
            hits["own"] += int(_counting_correct(y, [prev[x]], prev[x], train, test).sum())
            for name, col in others:
                hits[name] += int(_counting_correct(y, [prev[x], col], prev[x], train, test).sum())
        results = {name: 100.0 * h / n if n else np.nan for name, h in hits.items()}
        ranked = sorted(((v, name) for name, v in results.items() if name != "own"),
                        key=lambda t: (-t[0], t[1]))[:top]
        row = {"variable": x, "same_as_before_pct": sab, "own_previous_pct": results["own"]}
        for i, (v, name) in enumerate(ranked, start=1):
            row[f"parent_{i}"] = name
            row[f"parent_{i}_pct"] = v
        row["gain"] = max([results["own"], *(v for v, _ in ranked)]) - sab
        rows.append(row)
    return pd.DataFrame(rows)
