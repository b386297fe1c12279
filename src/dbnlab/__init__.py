"""dbnlab: learn a robot's behaviour model as a Dynamic Bayesian Network with hidden variables,
and use the learned model online as a dynamic decision network.

The main entry points: :class:`dbnlab.DBN` (a discrete two-slice DBN with its inference and
learning methods) and the ``dbnlab`` command (:mod:`dbnlab.cli`).
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["DBN", "Variable", "__version__"]


def __getattr__(name: str):
    # Lazy: importing dbnlab stays cheap (the CLI, the notebooks' first cell).
    if name in ("DBN", "Variable"):
        from dbnlab import model

        return getattr(model, name)
    raise AttributeError(f"module 'dbnlab' has no attribute {name!r}")
