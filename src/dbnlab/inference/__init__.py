"""Inference on a DBN, as functions of the model and the data.

- :mod:`dbnlab.inference.exact` — exact forward/backward over the joint hidden state (an
  input-driven HMM once the observed variables are given): filtering, smoothing, pairwise
  posteriors, Viterbi, log-likelihood, one-step prediction, expected counts for EM.
- :mod:`dbnlab.inference.particle` — the particle filter over all variables (any missing-value
  pattern, online step-by-step use).
- :mod:`dbnlab.inference.resampling` — resampling schemes ``ancestors = scheme(weights, n, rng=...)``.
"""
