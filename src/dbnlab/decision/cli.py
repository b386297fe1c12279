"""``dbnlab behaviors``: the behaviours of Table 2 with a learned model."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dbnlab.errors import ParameterError

if TYPE_CHECKING:
    from dbnlab.decision.controller import DecisionSettings


def decision_settings(pairs: Sequence[tuple[str, Any]] | None) -> DecisionSettings:
    """The :class:`~dbnlab.decision.controller.DecisionSettings` of ``--set NAME=VALUE`` pairs
    (the defaults for the others); a setting given twice, an unknown name or a wrong value is a
    :class:`~dbnlab.errors.ParameterError` naming it."""
    from dbnlab.decision.controller import DecisionSettings

    values: dict[str, Any] = {}
    for name, value in pairs or ():
        if name in values:
            raise ParameterError(f"--set {name} given twice")
        values[name] = value
    return DecisionSettings.from_mapping(values)


def behaviors_command(args: argparse.Namespace) -> int:
    """``dbnlab behaviors --model MODEL --maps DIR --runs N [--static-runs M] [--behaviors a,b]
    --seed S --out DIR [--n-jobs J] [--set NAME=VALUE ...]``: runs every behaviour on every map
    x run and writes ``table2.csv``, ``table2.md``, ``runs.csv``, ``behaviors.json`` and
    ``recordings/`` into ``--out``, and with hand-tuned among them ``paired.csv``: every other
    behaviour against it on the same worlds (:func:`~dbnlab.decision.behaviors.paired_comparison`). ``--static-runs``: runs per map of the behaviours that do
    not decide (random, hand-tuned, best-static; a simulation each), default ``--runs``.
    ``--set``: the model's behaviours decide with these settings
    (:class:`~dbnlab.decision.controller.DecisionSettings`, e.g. ``--set tie_z=1.5``), the
    others at their defaults; they are checked before any navigation runs.

    ``best-static`` is the best row of the simulator's committed static sweep of the train maps
    (``docs/sweep*.csv``). Without that table it is left out of the default set; asked for
    explicitly, it is searched over every parameter combination on the project's train maps
    (``data/maps/train``; long: 576 static sets x the train maps), once, and cached as
    ``<out>/best_static.json``.
    """
    import sys

    import numpy as np

    from dbnlab.decision.behaviors import (
        paired_comparison,
        parse_behaviors,
        project_sweep_table,
        run_behaviors,
    )
    from dbnlab.fileio import atomic_write_text

    names = list(parse_behaviors(args.behaviors))
    settings = decision_settings(getattr(args, "settings", None))
    sweep = project_sweep_table()
    if args.behaviors is None and sweep is None and "best-static" in names:
        names.remove("best-static")
        print("best-static left out: no committed sweep table (docs/sweep*.csv); ask for it with "
              "--behaviors to search all static sets on the train maps", file=sys.stderr)
    from dbnlab.stages import staged_output

    # an error or a kill leaves --out as it was; the outputs of an earlier run that this one
    # does not write (recordings, timings) go
    with staged_output(args.out, replaces=("recordings", "timings.csv", "decisions.parquet",
                                           "tracks.parquet", "paired.csv")) as staging:
        table, runs = run_behaviors(
            args.maps, runs=args.runs, seed=args.seed, out=staging, behaviors=names,
            model=args.model, n_jobs=args.n_jobs, sweep=sweep, settings=settings,
            static_runs=getattr(args, "static_runs", None),
        )
        paired = None
        if "hand-tuned" in names and len(names) > 1:
            paired = paired_comparison(runs, "hand-tuned", rng=np.random.default_rng(args.seed))
            atomic_write_text(staging / "paired.csv", paired.to_csv(index=False, float_format="%.4f"))
    cols = ["behavior", "runs", "success_pct", "success_lo", "success_hi", "mean_time_s",
            "std_time_s", "aggressive_s", "shy_s"]
    print(table[cols].to_string(index=False, float_format=lambda x: f"{x:.1f}"))
    if paired is not None:
        print("\nagainst hand-tuned on the same worlds (McNemar's exact p; time gain over the worlds "
              "both succeeded in, 95 % bootstrap interval):")
        print(paired.drop(columns="reference").to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    print(f"wrote {Path(args.out) / 'table2.csv'}" + (" and paired.csv" if paired is not None else ""))
    return 0
