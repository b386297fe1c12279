"""Estimators of a DBN's CPDs.

- :mod:`dbnlab.learning.em` — exact EM (accumulate expected counts, then maximise), restarts,
  convergence monitor, confidence counts.
- :mod:`dbnlab.learning.counting` — counting MLE with Dirichlet pseudo-counts (fully observed).
- :mod:`dbnlab.learning.particle_em` — the paper's particle EM (Algorithms 2 and 3).
- :mod:`dbnlab.learning.pooled` — pooled (logistic, additive in the parents) CPDs fitted in the
  M-step and evaluated into tables.
- :mod:`dbnlab.learning.hazard` — a correction of the failure hazard fitted on runs that hold
  their parameters.
"""
