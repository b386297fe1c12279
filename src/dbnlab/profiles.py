"""Report profiles: the parameters every notebook of ``notebooks/`` runs with.

``PROFILES[profile]["common"]`` goes to every notebook; ``PROFILES[profile][stem]`` only to the
notebook ``notebooks/<stem>.py``. The runner (:mod:`dbnlab.report`) adds ``profile``, ``seed``,
``reports_dir`` and ``data_dir`` itself. ``smoke`` is small enough for the test suite; ``paper`` is
the study (``make report``).
"""

from __future__ import annotations

from typing import Any

from dbnlab.decision.rewards import DEFAULT_DISCOUNT

PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    "smoke": {
        "common": {"seed": 7, "data_subdir": "smoke", "n_jobs": 2},
        "01-simulate": {"n_runs": 4, "min_rows": 0, "max_maps": 2, "n_trajectories": 2},
        "02-features": {"window": 5},
        "03-structure": {"n_env": 3, "n_state": 4},
        "04-learning": {"variants": ["cause"], "n_env": [2], "n_state": [3],
                        "holdout_fraction": 0.3, "max_iter": 5, "particle_max_iter": 2,
                        "n_particles": 100, "validation_runs": 0, "calibration_runs": 1,
                        "calibration_check_runs": 0},
        "05-table1": {"n_folds": 2, "max_iter": 5, "hmm_states": 4, "n_boot": 200, "unseen_runs": 1},
        "06-table2": {"navigations": 2, "static_navigations": 4, "max_maps": 2, "max_time_s": 30.0,
                      "behaviors": ["random", "hand-tuned", "efficient", "friendly", "mixed"],
                      "settings": {"n_belief": 100, "n_particles": 16, "horizon": 15}},
        "07-replay": {"n_summary": 3},
    },
    "paper": {
        "common": {"seed": 2024, "data_subdir": "", "n_jobs": -1},
        # 240 runs, twice the paper's 120: with 120 the learned failure hazard is too coarse
        # for the decision layer (measured before the operator's label joined the hazard:
        # direct-hazard 4 x 8, efficient on the test maps: 93 % success
        # in 42.7 s; learned on 240 runs: 100 % in 40.2 s; hand-tuned: 100 %, 48.7 s). 480 runs
        # (seed 2024, min_rows 28000; the report's structure, 6 x 8 hidden states, EM as in
        # notebook 04; the test maps not run) drove faster and less safely: efficient on the train
        # maps (24 navigations, seed 12) 22 of 24 in 39.1 s and on 8 fresh maps (`dbnlab maps
        # --n 8 --seed 777`, 32 navigations, seed 31) 29 of 32 in 39.0 s, against 23 of 24 in
        # 43.3 s and 32 of 32 in 44.4 s with the report's 240 (hand-tuned: 24 of 24 in 49.6 s,
        # 29 of 32 in 50.1 s)
        "01-simulate": {"n_runs": 240, "min_rows": 14000, "max_maps": None, "n_trajectories": 3},
        "02-features": {"window": 5},
        "03-structure": {"n_env": 4, "n_state": 5},
        "04-learning": {"variants": None, "n_env": [2, 4, 6], "n_state": [3, 5, 8],
                        "holdout_fraction": 0.2, "max_iter": 40, "particle_max_iter": 10,
                        "n_particles": 500, "validation_runs": 3,
                        # the hazard correction on held-parameter navigations is measured but
                        # off. With 60 random-static runs per train map (+200 s) it forecasts the
                        # held sets' one-step failures better (at 0.55 m/s 12.8 for 13, against
                        # 21.2 uncorrected), but efficient, 48 train-map navigations per seed,
                        # failed more: at seeds 13 and 14 91.7 % in 41.8 s and 85.4 % in 42.3 s,
                        # against 97.9 % in 42.2 s and 89.6 % in 41.9 s (a correction fitted on
                        # other runs: 95.8 % in 40.5 s and 91.7 % in 40.4 s at seeds 12 and 13,
                        # against 95.8 % in 41.8 s and 97.9 % in 42.2 s); mixed drove faster
                        # (97.9 % in 55.9 s, 9.7 s aggressive, against 97.9 % in 85.5 s, 5.1 s)
                        "calibration_runs": 0, "calibration_check_runs": 0},
        "05-table1": {"n_folds": 10, "max_iter": 40, "hmm_states": 20, "n_boot": 1000, "unseen_runs": 5},
        # the discount (0.975) is chosen on the train maps' static sweep and checked on fresh
        # generated maps; the test maps had been run at the earlier 0.97 (docs/findings.md):
        # see dbnlab.decision.rewards.DEFAULT_DISCOUNT
        # 120 navigations (20 per test map) for random, hand-tuned and best-static: a
        # simulation each (no decisions), for intervals about half as wide
        "06-table2": {"navigations": 30, "static_navigations": 120, "max_maps": None,
                      "max_time_s": None, "behaviors": None,
                      "settings": {"n_belief": 300, "n_particles": 50, "horizon": 250,
                                   "discount": DEFAULT_DISCOUNT},
                      "best_static_runs": 1},
        "07-replay": {"n_summary": 6},
    },
}
