"""Estimators of a DBN's CPDs.

- :mod:`dbnlab.learning.em` — exact EM (accumulate expected counts, then maximise), restarts,
  convergence monitor, confidence counts.
- :mod:`dbnlab.learning.counting` — counting MLE with Dirichlet pseudo-counts (fully observed).
- :mod:`dbnlab.learning.particle_em` — the paper's particle EM (Algorithms 2 and 3).
"""
