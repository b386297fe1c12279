"""``dbnlab simulate``: N runs on each map, raw logs and ``runs.csv`` (and recordings);
``dbnlab maps``: a new set of procedural maps (missions the model has never seen)."""

from __future__ import annotations

import argparse
import glob
import os
import sys

from dbnlab.errors import ParameterError
from dbnlab.fileio import MAX_MAP_NAME_CHARS, name_problem
from dbnlab.navigation.generator import generate_map_set
from dbnlab.navigation.schedules import schedule_factory
from dbnlab.navigation.sim import simulate_many, summarize
from dbnlab.navigation.world import load_maps
from dbnlab.stages import staged_output


def simulate_command(args: argparse.Namespace) -> int:
    """Validate every map and the schedule first (nothing is written on an error), then run
    ``args.runs`` runs per map in parallel and write ``<out>/raw/*.parquet`` and
    ``<out>/runs.csv`` (``<out>/runs/*.rrd`` with ``--record``). Prints a summary line per
    schedule to stderr."""
    factory = schedule_factory(args.schedule)
    worlds = load_maps(args.maps)
    n_jobs = int(getattr(args, "n_jobs", -1) or -1)
    if n_jobs == 0 or n_jobs < -1:
        raise ParameterError(f"--n-jobs {n_jobs}: expected a positive number or -1 (all cores)")
    if n_jobs == -1:
        n_jobs = os.cpu_count() or 1
    # an error or a kill leaves --out as it was; recordings of an earlier --record run go
    with staged_output(args.out, replaces=("raw", "runs", "runs.csv")) as staging:
        runs, _ = simulate_many(
            worlds, args.runs, factory, args.seed, n_jobs=n_jobs, out=staging,
            record=bool(getattr(args, "record", False)),
        )
    s = summarize(runs).iloc[0]
    causes = ", ".join(f"{c[5:]} {int(s[c])}" for c in s.index if c.startswith("fail_") and int(s[c]))
    print(
        f"dbnlab simulate: {len(runs)} runs, schedule {s['schedule']}: success {s['success_pct']:.1f} %, "
        + (f"mean time {s['mean_time_s']:.1f} s" if s["success_pct"] > 0 else "no run succeeded")
        + f"; failures: {causes or 'none'}; wrote {args.out}",
        file=sys.stderr,
    )
    return 0


def maps_command(args: argparse.Namespace) -> int:
    """Write ``args.n`` procedural maps ``<prefix>-NN.json`` into ``args.out``
    (:func:`dbnlab.navigation.generator.generate_map_set`: the generator of the committed train
    and test maps, from another seed). Every map is validated by reading it back before any is
    moved into place; the same seed gives byte-identical files."""
    prefix = str(args.prefix)
    problem = name_problem(f"{prefix}-00", MAX_MAP_NAME_CHARS)
    if problem is not None:
        raise ParameterError(f"--prefix {prefix!r}: expected a plain file-name prefix (the map names "
                             f"PREFIX-NN {problem})")
    # maps of an earlier, larger set with this prefix go
    with staged_output(args.out, replaces=(f"{glob.escape(prefix)}-*.json",)) as staging:
        paths = generate_map_set(staging, int(args.n), seed=int(args.seed), prefix=prefix)
        worlds = load_maps(staging)
    for w in worlds:
        kinds = " > ".join(z.type for z in w.zones if z.type != "door")
        print(f"  {w.name}: {kinds}, {len(w.people)} people, time limit {w.time_limit_s:.0f} s", file=sys.stderr)
    print(f"dbnlab maps: {len(paths)} maps from seed {args.seed}; wrote {args.out}", file=sys.stderr)
    return 0
