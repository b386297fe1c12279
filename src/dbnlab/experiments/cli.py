"""``dbnlab learn``: learn the navigation DBN from a discrete dataset and save it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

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
    from dbnlab.errors import DataError
    from dbnlab.experiments.learning import (
        dataset_paths,
        default_template,
        learn_navigation,
        load_dataset,
        save_navigation_model,
    )
    from dbnlab.features.discretise import Discretisers

    data, discretisers = load_dataset(args.data)
    if discretisers is not None:  # they go into the model: refuse them here, not in `behaviors`
        try:
            held = Discretisers.from_json(discretisers)
        except DataError as err:
            raise DataError(f"{dataset_paths(args.data)[1]}: unusable discretisers ({err})") from None
        missing = [c for c in data.columns if c != "run" and c not in held]
        if missing:
            raise DataError(f"{dataset_paths(args.data)[1]}: no discretiser for the dataset's column(s) {missing}")
    if getattr(args, "calibrate", None):  # checked before EM, not after it
        from dbnlab.navigation import load_maps

        if discretisers is None:
            raise DataError(f"{args.data}: no discretisers next to the dataset; --calibrate needs them "
                            "to read the calibration navigations")
        load_maps(args.calibrate)
    elif discretisers is None:
        print(f"dbnlab learn: warning: {args.data} has no discretisers beside the dataset; the model "
              "will not read raw logs (`dbnlab explain`, `dbnlab behaviors` need them)", file=sys.stderr)
    seeds = np.random.SeedSequence(args.seed).spawn(2)
    try:
        template = default_template(args.variant, states_from=discretisers if discretisers else data,
                                    rng=np.random.default_rng(seeds[0]))
        fit_seed = int(seeds[1].generate_state(1)[0])
        model, info = learn_navigation(
            template, data, method=args.method, seed=fit_seed, max_iter=args.max_iter,
            discretisers=discretisers, progress=sys.stderr.isatty(),
        )
    except DataError as err:  # about the data: name the dataset file
        where = str(dataset_paths(args.data)[0])
        if where in str(err):
            raise
        raise DataError(f"{where}: {err}") from None
    model.metadata["learning"]["cli_seed"] = int(args.seed)
    note = ""
    if getattr(args, "calibrate", None):
        from dbnlab.experiments.learning import CALIBRATION_RUNS, calibrate_hazard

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


def _read_logs(source: str) -> tuple[list[Any], dict[str, str], list[str]]:
    """``(raw logs, {run_id: map name}, their files)`` from a ``dbnlab simulate`` folder
    (``runs.csv`` + ``raw/``, the map names from ``runs.csv``), a folder of raw-log parquet
    files, or one such file (no map names: give ``--maps`` one map file)."""
    from dbnlab.errors import DataError
    from dbnlab.fileio import listed_files, name_problem
    from dbnlab.rawlog import check_log_holds_run, read_raw_log, read_runs_table

    def read(p: Path) -> Any:
        # the features' own checks apply when the log is read through them (observe_logs: NaN
        # in a measured column is a missing value there, as for `dbnlab dataset`); here only
        # what this command needs of every log: a run_id that can name its files
        log = read_raw_log(p, validate=False)
        if "run_id" not in log.columns:
            raise DataError(f"{p}: missing column(s) ['run_id'] (see docs/raw-log.md)")
        ids = log["run_id"].dropna().astype(str).unique()
        for rid in ids:
            problem = name_problem(rid)
            if problem is not None:
                raise DataError(f"{p}: column 'run_id': {rid!r} {problem} (it names the run's files)")
        return log

    path = Path(source)
    if path.is_file():
        return [read(path)], {}, [str(path)]
    if not path.is_dir():
        raise DataError(f"{source}: no such raw log or folder")
    if (path / "runs.csv").is_file() and (path / "raw").is_dir():
        runs = read_runs_table(path / "runs.csv")
        ids = runs["run_id"].astype(str)
        files = [path / "raw" / f"{r}.parquet" for r in ids]
        logs = [check_log_holds_run(read(f), f, r) for f, r in zip(files, ids)]
        return logs, dict(zip(ids, runs["map"].astype(str))), [str(f) for f in files]
    if (path / "raw").is_dir() and not (path / "runs.csv").exists():
        raise DataError(f"{source}: a `dbnlab simulate` folder without its runs.csv "
                        "(give the folder of parquet files, raw/, or restore runs.csv)")
    files = listed_files(path, ".parquet")
    if not files:
        raise DataError(f"{source}: no raw logs (*.parquet, or a `dbnlab simulate` folder with runs.csv)")
    return [read(f) for f in files], {}, [str(f) for f in files]


def explain_command(args: argparse.Namespace) -> int:
    """``dbnlab explain --model MODEL --logs LOGS --out DIR [--maps MAPS] [--plots N]``.

    Turns each raw log of ``LOGS`` (a ``dbnlab simulate`` folder, a folder of raw-log parquet
    files in the documented schema, or one file) into the model's discrete rows with the model's
    own discretisers (the online feature path), and writes into ``DIR``
    (:func:`dbnlab.experiments.explain.explain`): ``steps.csv`` (every step: the observed
    values, the Viterbi and smoothed hidden states, the one-step predictions and whether they
    were right, the one-step failure probability), ``summary.{csv,md}`` (one-step accuracy per
    variable beside same-as-before), ``hidden_states.{csv,md}`` (what each hidden state makes
    likely, and the zones where it occurs when the logs carry them), timelines of the first
    ``N`` runs (``figures/<run>.png``) and, with ``MAPS`` and logs that carry the simulator's
    ``truth_*`` columns, a rerun recording per run with the hidden trajectory and the
    predictions as timelines (``recordings/<run>.rrd``). ``MAPS``: one map file for every
    run, or a folder where the map that ``runs.csv`` names for the run is found. Written into
    a staging folder and moved into ``DIR`` at the end.
    """
    import matplotlib.pyplot as plt
    from tqdm.auto import tqdm

    from dbnlab.errors import DataError
    from dbnlab.experiments.explain import (
        _find_map,
        explain,
        hidden_state_profiles,
        observe_logs,
        plot_viterbi_timeline,
        prediction_timelines,
        viterbi_timelines,
    )
    from dbnlab.features.discretise import Discretisers
    from dbnlab.model.dbn import DBN
    from dbnlab.navigation import load_map
    from dbnlab.report import save_figure, write_table
    from dbnlab.stages import staged_output

    model = DBN.load(args.model)
    Discretisers.of_model(model, str(args.model))
    if args.maps and not Path(args.maps).exists():
        raise DataError(f"--maps {args.maps}: no such map file or folder")
    logs, map_names, sources = _read_logs(args.logs)
    one_map = load_map(args.maps) if args.maps and Path(args.maps).is_file() else None
    data, zone = observe_logs(model, logs, sources=sources)
    result = explain(model, data)
    profiles = hidden_state_profiles(model, data, result.path, zones=zone)
    run_ids = [str(log["run_id"].iloc[0]) for log in logs]
    recorded, skipped, no_map = 0, "", []
    # the figures and recordings of an earlier explain into --out go with it
    with staged_output(args.out, replaces=("figures", "recordings")) as out:
        result.steps.to_csv(out / "steps.csv", index=False, float_format="%.6g", lineterminator="\n")
        write_table(result.summary, "summary", out)
        write_table(profiles, "hidden_states", out)
        for run_id in run_ids[: args.plots]:
            sel = (data["run"] == run_id).to_numpy()
            fig = plot_viterbi_timeline(model, data[sel], result.path[sel],
                                        zones=None if zone is None else zone[sel],
                                        title=f"{run_id}: Viterbi hidden trajectory")
            save_figure(fig, run_id, out)
            plt.close(fig)
        if args.maps:
            from dbnlab.navigation import record_run

            for run_id, log in tqdm(list(zip(run_ids, logs)), desc="recordings", disable=not sys.stderr.isatty()):
                if "truth_x" not in log.columns:
                    skipped = "the logs carry no truth_* columns (the robot's pose and the people)"
                    break
                world = one_map or _find_map(map_names.get(run_id, ""), args.maps)
                if world is None:
                    no_map.append(run_id)
                    continue
                sel = (data["run"] == run_id).to_numpy()
                extra = {**viterbi_timelines(model, result.path[sel], data[sel]),
                         **prediction_timelines(result, run_id)}
                record_run(log, world, out / "recordings" / f"{run_id}.rrd", extra=extra)
                recorded += 1
    if no_map:
        skipped = (f"no map for {len(no_map)} run(s) in {args.maps} (first {no_map[0]!r}; maps are "
                   "found by the file name runs.csv gives, e.g. train-00.json)")
    mean = result.summary.iloc[-1]
    print(f"explained {len(logs)} run(s), {len(data)} steps, with {args.model}: log-likelihood "
          f"{result.log_likelihood_per_step:.3f} per step; one-step prediction {mean['dbn_pct']:.1f} % "
          f"(same-as-before {mean['same_as_before_pct']:.1f} %); wrote {args.out}"
          + (f" ({recorded} recording(s))" if args.maps else "")
          + (f"; some recordings skipped: {skipped}" if skipped else ""))
    return 0
