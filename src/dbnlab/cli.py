"""The ``dbnlab`` command.

Every subcommand parses its arguments here and calls a function of the package, the same function
the notebooks call. Errors about the user's input (:class:`dbnlab.errors.InputError`) print one
line and exit with code 2; a file-system error while working (a full disk, a folder that cannot
be written) prints one line naming the file and exits with code 1; Ctrl-C exits with 130 and a
``SIGTERM`` with 143, each after the staged outputs are cleaned up. ``--debug`` shows the
traceback instead.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from dbnlab.errors import InputError, ParameterError

# subcommand -> "module:function"; the function takes the parsed argparse.Namespace and returns
# an exit code (or None for 0).
HANDLERS: dict[str, str] = {
    "simulate": "dbnlab.navigation.cli:simulate_command",
    "maps": "dbnlab.navigation.cli:maps_command",
    "dataset": "dbnlab.features.cli:dataset_command",
    "learn": "dbnlab.experiments.cli:learn_command",
    "behaviors": "dbnlab.decision.cli:behaviors_command",
    "explain": "dbnlab.experiments.cli:explain_command",
    "report": "dbnlab.report:report_command",
}


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _non_negative(what: str) -> Callable[[str], int]:
    """An argparse type: a non-negative integer, the error naming ``what``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a non-negative {what}, got {text!r}") from None
        if value < 0:
            raise argparse.ArgumentTypeError(f"expected a non-negative {what}, got {value}")
        return value

    return parse


_non_negative_int = _non_negative("integer")
_seed = _non_negative("integer seed")


def _n_jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer or -1 (all cores), got {text!r}") from None
    if value == 0 or value < -1:
        raise argparse.ArgumentTypeError(f"expected a positive integer or -1 (all cores), got {value}")
    return value


def _setting(text: str) -> tuple[str, object]:
    """An argparse type: ``NAME=VALUE`` with a JSON value (``tie_z=1.5``, ``guard_start=true``,
    ``start={"max_v": 0.55, ...}``); a value that is not JSON is taken as a string."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    from dbnlab.fileio import loads_json

    try:
        return name, loads_json(value)
    except ValueError:
        return name, value


def _scheduler_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the parallel work on this Dask distributed scheduler (e.g. tcp://host:8786)",
    )


@contextlib.contextmanager
def _backend(scheduler: str | None):
    """Route joblib's parallel work to a Dask cluster while a command runs, when asked."""
    if not scheduler:
        yield
        return
    import joblib

    try:
        from distributed import Client

        client = Client(scheduler, timeout="30s")
    except (OSError, ValueError, TimeoutError) as err:
        raise ParameterError(f"--scheduler {scheduler}: cannot connect ({err})") from None
    try:
        with joblib.parallel_config(backend="dask", wait_for_workers_timeout=60):
            yield
    finally:
        client.close()


class _HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless it has none (``None``, a flag) or its
    help already says what it is."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (action.option_strings and not any(action.default is x for x in (None, False, argparse.SUPPRESS))
                and "default" not in text):
            text += (" " if text else "") + "(default: %(default)s)"
        return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dbnlab",
        description="Learn a robot's behaviour model as a DBN and use it to tune its controller.",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=functools.partial(argparse.ArgumentParser,
                                                               formatter_class=_HelpFormatter))

    p = sub.add_parser("simulate", help="simulate navigations and write raw 2.5 Hz logs")
    p.add_argument("--maps", required=True, help="a folder of dbnlab-map/1 JSON files (or one file)")
    p.add_argument("--runs", type=_positive_int, default=1, help="runs on each map")
    p.add_argument("--schedule", default="random", help="random | random-static | hand-tuned | oracle | static:<v1,..,v5>")
    p.add_argument("--seed", type=_seed, default=0, help="the runs' seed (the same seed, the same logs)")
    p.add_argument("--out", required=True, help="output folder (raw logs and runs.csv)")
    p.add_argument("--n-jobs", type=_n_jobs, default=-1, help="parallel processes (-1: all cores)")
    p.add_argument("--record", action="store_true", help="also write a rerun recording per run")
    _scheduler_option(p)

    p = sub.add_parser("maps", help="generate new procedural maps (missions no model has seen)")
    p.add_argument("--n", type=_positive_int, default=8, help="number of maps")
    p.add_argument("--seed", type=_seed, default=0, help="the set's seed (the same seed, the same maps)")
    p.add_argument("--prefix", default="map", help="file names <prefix>-NN.json")
    p.add_argument("--out", required=True, help="output folder")

    p = sub.add_parser("dataset", help="raw logs -> features -> discrete navigation dataset")
    p.add_argument("--raw", required=True, help="folder written by `dbnlab simulate`")
    p.add_argument("--out", required=True, help="output folder (parquet dataset, discretisers, data card)")
    p.add_argument("--seed", type=_seed, default=0, help="the discretisers' seed (k-means)")
    p.add_argument("--n-jobs", type=_n_jobs, default=-1, help="parallel processes for the features (-1: all cores)")

    p = sub.add_parser("learn", help="learn the navigation DBN by EM and save it")
    p.add_argument("--data", required=True, help="folder written by `dbnlab dataset`")
    p.add_argument("--out", required=True, help="model file to write (e.g. data/models/navigation.dbn)")
    p.add_argument("--method", choices=["exact", "particle"], default="exact", help="EM: exact or the paper's particle EM")
    p.add_argument("--variant", default=None, help="structure variant (default: the package's)")
    p.add_argument("--max-iter", type=_positive_int, default=30, help="EM iterations at most")
    p.add_argument("--seed", type=_seed, default=0, help="the initial CPDs' seed")
    p.add_argument("--calibrate", default=None, metavar="MAPS",
                   help="recalibrate the failure hazard on navigations of these maps that hold their "
                        "parameters (the maps the training runs came from, e.g. data/maps/train)")
    p.add_argument("--calibrate-runs", type=_positive_int, default=None,
                   help="random-static navigations per map for --calibrate (default 60)")
    p.add_argument("--n-jobs", type=_n_jobs, default=-1, help="parallel processes for --calibrate (-1: all cores)")

    p = sub.add_parser("behaviors", help="run the behaviours of Table 2 with a learned model")
    p.add_argument("--model", required=True, help="a saved model (dbnlab learn)")
    p.add_argument("--maps", required=True, help="a folder of dbnlab-map/1 JSON files")
    p.add_argument("--runs", type=_positive_int, default=1, help="runs on each map and behaviour")
    p.add_argument("--static-runs", type=_positive_int, default=None,
                   help="runs on each map for random, hand-tuned and best-static (default: --runs)")
    p.add_argument("--behaviors", default=None, help="comma-separated subset (default: all)")
    p.add_argument("--seed", type=_seed, default=0, help="the worlds' and decisions' seed")
    p.add_argument("--out", required=True, help="output folder (table2.csv, runs.csv, recordings)")
    p.add_argument("--n-jobs", type=_n_jobs, default=-1, help="parallel processes (-1: all cores)")
    p.add_argument("--set", dest="settings", metavar="NAME=VALUE", type=_setting, action="append",
                   default=None, help="a decision setting of the model's behaviours (a field of "
                   "dbnlab.decision.controller.DecisionSettings, the value in JSON), e.g. "
                   "--set tie_z=1.5 --set guard_start=true; repeatable")
    _scheduler_option(p)

    p = sub.add_parser("explain", help="explain and predict raw logs with a learned model (Viterbi, one-step predictions)")
    p.add_argument("--model", required=True, help="a saved model (dbnlab learn)")
    p.add_argument("--logs", required=True,
                   help="a `dbnlab simulate` folder, a folder of raw-log parquet files, or one such file")
    p.add_argument("--out", required=True, help="output folder (steps.csv, summary, hidden states, figures)")
    p.add_argument("--maps", default=None,
                   help="a folder of dbnlab-map/1 files (or one map): also write a rerun recording per run")
    p.add_argument("--plots", type=_non_negative_int, default=10, help="timeline figures for the first N runs")

    p = sub.add_parser("report", help="run every notebook through papermill into reports/")
    p.add_argument("--profile", default="paper", help="smoke | paper")
    p.add_argument("--notebooks", default="notebooks", help="folder of notebooks (jupytext .py)")
    p.add_argument("--out", default="reports", help="report folder")
    p.add_argument("--seed", type=_seed, default=None, help="override the profile's seed")
    return parser


def _check_out(args: argparse.Namespace) -> None:
    """Refuse an ``--out`` that cannot be written, before any work is done. ``learn`` writes a
    model file there, the other commands a folder."""
    out = getattr(args, "out", None)
    if out is None:
        return
    path, want_file = Path(out), args.command == "learn"
    if path.exists() and path.is_dir() == want_file:
        raise ParameterError(f"--out {out}: is {'a folder' if want_file else 'a file'}; expected "
                             f"{'a model file' if want_file else 'a folder'} path")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ParameterError(f"--out {out}: {parent} is a file, not a folder")
            try:  # a real probe: permissions, read-only and virtual file systems alike
                with tempfile.TemporaryFile(dir=parent):
                    pass
            except OSError as err:
                raise ParameterError(f"--out {out}: cannot write into {parent} ({err.strerror})") from None
            break


class Terminated(KeyboardInterrupt):
    """``SIGTERM`` received: unwinds like Ctrl-C, so that staged outputs are cleaned up."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


@contextlib.contextmanager
def _sigterm_unwinds():
    """While the command runs, ``SIGTERM`` raises :class:`Terminated` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _handler(command: str) -> Callable[[argparse.Namespace], int | None]:
    module_name, _, func_name = HANDLERS[command].partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, func_name)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _sigterm_unwinds():
            _check_out(args)
            with _backend(getattr(args, "scheduler", None)):
                code = _handler(args.command)(args)
    except (InputError, ParameterError) as err:
        if args.debug:
            raise
        print(f"dbnlab {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if args.debug:
            raise
        where = f"{err.filename}: " if err.filename else ""
        print(f"dbnlab {args.command}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 1
    except Terminated:
        print(f"dbnlab {args.command}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"dbnlab {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
