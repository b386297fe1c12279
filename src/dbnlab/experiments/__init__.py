"""Experiments of the study: learning the navigation DBN and rebuilding Table 1 (paper §3, §5.1).

- :mod:`dbnlab.experiments.learning` -- exact and particle EM traced per iteration, held-out
  comparison of structure variants and hidden cardinalities, the saved model
  (``data/models/navigation.dbn``); notebook ``04-learning`` and ``dbnlab learn``.
- :mod:`dbnlab.experiments.crossval` -- n-fold cross-validation over runs of one-step-ahead
  prediction, the DBN and its baselines (same-as-before, no hidden variables, flat HMM,
  a classifier per variable) in the same folds, bootstrap intervals over runs.
- :mod:`dbnlab.experiments.table1` -- Table 1 beside the paper's, its figure, plain verdicts;
  notebook ``05-table1``.
- :mod:`dbnlab.experiments.explain` -- Viterbi hidden trajectories, profiles of hidden states,
  the path logged into a run's recording.
- :mod:`dbnlab.experiments.reuse` -- what keys the learning and cross-validation stages that
  notebooks 04 and 05 reuse (``data/interim/stages/``) while their inputs are unchanged.
- :mod:`dbnlab.experiments.cli` -- ``dbnlab learn``.
"""
