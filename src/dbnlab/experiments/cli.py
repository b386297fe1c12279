"""``dbnlab learn``: learn the navigation DBN from a discrete dataset and save it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def learn_command(args: argparse.Namespace) -> int:
    """``dbnlab learn --data DIR --out MODEL [--method exact|particle] [--variant V]
    [--max-iter N] --seed S [--calibrate MAPS [--calibrate-runs N]]``.

    Reads ``navigation.parquet`` (and its discretisers) from ``DIR`` or ``DIR/processed``, learns
    the default structure (or ``--variant``) on every run with the chosen EM, and writes the model
    with its discretisers and confidence counts to ``MODEL`` atomically; with ``--calibrate``,
    after recalibrating its failure hazard on held-parameter navigations of those maps
    (:func:`dbnlab.experiments.learning.calibrate_hazard`). The same functions as notebook 04
    (:mod:`dbnlab.experiments.learning`).
    """
    from dbnlab.experiments.learning import (
        default_template,
        learn_navigation,
        load_dataset,
        save_navigation_model,
    )

    data, discretisers = load_dataset(args.data)
    if discretisers is not None:  # they go into the model: refuse them here, not in `behaviors`
        from dbnlab.errors import DataError
        from dbnlab.experiments.learning import dataset_paths
        from dbnlab.features.discretise import Discretisers

        try:
            Discretisers.from_json(discretisers)
        except (DataError, KeyError, TypeError, ValueError) as err:
            raise DataError(f"{dataset_paths(args.data)[1]}: unusable discretisers ({err})") from None
    seeds = np.random.SeedSequence(args.seed).spawn(2)
    template = default_template(args.variant, states_from=discretisers if discretisers else data,
                                rng=np.random.default_rng(seeds[0]))
    fit_seed = int(seeds[1].generate_state(1)[0])
    model, info = learn_navigation(
        template, data, method=args.method, seed=fit_seed, max_iter=args.max_iter,
        discretisers=discretisers, progress=sys.stderr.isatty(),
    )
    model.metadata["learning"]["cli_seed"] = int(args.seed)
    note = ""
    if getattr(args, "calibrate", None):
        from dbnlab.errors import DataError
        from dbnlab.experiments.learning import CALIBRATION_RUNS, calibrate_hazard

        if discretisers is None:
            raise DataError(f"{args.data}: no discretisers next to the dataset; --calibrate needs them "
                            "to read the calibration navigations")
        model, correction, _ = calibrate_hazard(model, args.calibrate, discretisers,
                                                runs=args.calibrate_runs or CALIBRATION_RUNS,
                                                seed=int(seeds[1].generate_state(2)[1]), n_jobs=args.n_jobs,
                                                progress=sys.stderr.isatty())
        note = (f"; failure hazard recalibrated on {correction.n_runs} navigations of {args.calibrate} "
                f"({correction.n_failures} failures; {correction.nll_before:.1f} -> {correction.nll_after:.1f} nats)")
    path = save_navigation_model(model, Path(args.out))
    status = "converged" if info["converged"] else "stopped"
    print(
        f"learned {model!r} by {args.method} EM on {len(data)} rows: {status} after "
        f"{info['n_iter']} iterations ({info['seconds_per_iter']:.2f} s/iteration), "
        f"log-likelihood {model.metadata['learning']['log_likelihood_per_step']:.4f} per step; "
        f"wrote {path}{note}"
    )
    return 0
