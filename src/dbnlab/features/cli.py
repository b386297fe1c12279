"""``dbnlab dataset``: raw logs -> features -> discrete navigation dataset."""

from __future__ import annotations

import argparse
import sys
import time

from dbnlab.features.dataset import build_dataset


def dataset_command(args: argparse.Namespace) -> int:
    """``dbnlab dataset --raw DIR --out DIR --seed S [--n-jobs J]`` (see :func:`build_dataset`)."""
    start = time.perf_counter()
    result = build_dataset(args.raw, args.out, seed=args.seed, n_jobs=getattr(args, "n_jobs", 1))
    card = result.card
    dropped = card.get("dropped_runs") or []
    print(
        f"dbnlab dataset: {card['rows']} rows, {card['runs']} runs -> {result.paths['dataset']} "
        f"(distinct observations {card['distinct_observations']} of {card['observation_space']:.3g}; "
        f"{time.perf_counter() - start:.1f} s)"
        + (f"; {len(dropped)} run(s) too short to learn from left out (listed in the data card)"
           if dropped else "")
    )
    empty = [name for name, v in card.get("variables", {}).items()
             if isinstance(v, dict) and v.get("missing") == card["rows"] and card["rows"]]
    if empty:
        print(f"dbnlab dataset: warning: variable(s) {empty} missing on every row", file=sys.stderr)
    return 0
