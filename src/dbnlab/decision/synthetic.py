"""A synthetic model with the navigation model's shape, for tests and benchmarks of the decision
layer when no learned model is at hand.

Five controllable roots with the simulator's level counts (4, 3, 4, 3, 3: 432 combinations), five
environment, four robot and five mission variables, and the two hidden variables, linked the way
the paper's Figure 2 and 3 describe (environment and parameters act on the robot and the mission,
every variable depends on its own previous value, the robot state acts on the perceived
environment). CPD rows are random except the mission's progress and status, which are made to
behave like a navigation: progress steps forward faster when the robot moves fast, the status stays
``normal`` until ``end`` (likely only near the goal) or ``fail`` (likelier at high speed in clutter).
Training counts for the confidence classes are random, many rows barely seen.

Two layouts (:data:`LAYOUTS`): ``"figure"``, the paper's Figures 2 and 3, where the parameters act
on the hidden state and on every robot variable, so that every candidate is projected; and
``"direct"``, the layout of the report's learned model (structure variant ``direct-hazard`` of
:mod:`dbnlab.features.structure`), where they act through direct links only: max v on v, max ω
on ω, and max v, security distance and size growing on the status's failure hazard. Linearity
then acts on nothing, and max ω on nothing the rewards or the status read, so the candidates
that differ only in them are projected once.
"""

from __future__ import annotations

import numpy as np

from dbnlab.errors import ParameterError
from dbnlab.model.dbn import DBN, Variable

LAYOUTS: tuple[str, ...] = ("figure", "direct")
"""The parameters' links of :func:`navigation_like_model` (module docstring)."""

LEVELS: dict[str, int] = {
    "size_growing": 4,
    "security_distance": 3,
    "max_v": 4,
    "max_w": 3,
    "linearity": 3,
}


def navigation_like_model(*, rng: np.random.Generator, n_env: int = 4, n_state: int = 6,
                          layout: str = "figure") -> DBN:
    """A random :class:`~dbnlab.model.dbn.DBN` shaped like the navigation model, with
    ``confidence_counts_`` set; ``layout`` one of :data:`LAYOUTS` (module docstring)."""
    if layout not in LAYOUTS:
        raise ParameterError(f"unknown layout {layout!r}; known: {list(LAYOUTS)}")
    direct = layout == "direct"
    params = [Variable.with_cardinality(n, k) for n, k in LEVELS.items()]
    env = [Variable.with_cardinality(n, k) for n, k in
           [("cluttering", 4), ("obstacle_angle", 5), ("obstacle_distance", 4), ("segments", 4), ("valleys", 3)]]
    robot = [Variable.with_cardinality(n, k) for n, k in [("v", 4), ("w", 4), ("dv", 3), ("dw", 3)]]
    mission = [
        Variable.with_cardinality("goal_delta", 3),
        Variable("mission_achieved", ("0-25%", "25-50%", "50-75%", "75-100%")),
        Variable("mission_status", ("begin", "normal", "end", "fail")),
        Variable("strategy", ("HSGR", "HSWR", "HSNR", "LS1", "LS2", "STOP")),
        Variable("adequacy", ("good", "aggressive", "shy")),
    ]
    hidden = [Variable.with_cardinality("hidden_env", n_env, hidden=True),
              Variable.with_cardinality("hidden_state", n_state, hidden=True)]
    variables = params + env + robot + mission + hidden
    parents: dict[str, list[tuple[str, int]]] = {
        "hidden_env": [("hidden_env", 1), ("hidden_state", 1)],
        "hidden_state": [("hidden_state", 1), ("hidden_env", 0)] if direct else [
            ("hidden_state", 1), ("hidden_env", 0), ("size_growing", 0), ("security_distance", 0), ("max_v", 0)],
    }
    for v in env:
        parents[v.name] = [("hidden_env", 0), (v.name, 1)]
    for v in robot:
        if direct:
            cap = {"v": [("max_v", 0)], "w": [("max_w", 0)]}.get(v.name, [])
            parents[v.name] = [("hidden_state", 0), *cap, (v.name, 1)]
        else:
            parents[v.name] = [("hidden_state", 0), ("max_v", 0), ("max_w", 0), ("linearity", 0), (v.name, 1)]
    parents["goal_delta"] = [("v", 0), ("hidden_env", 0), ("goal_delta", 1)]
    parents["mission_achieved"] = [("goal_delta", 0), ("mission_achieved", 1)]
    hazard = [("size_growing", 0), ("security_distance", 0), ("max_v", 0)] if direct else []
    parents["mission_status"] = [("mission_achieved", 0), ("hidden_state", 0), ("v", 0), *hazard,
                                 ("mission_status", 1)]
    parents["strategy"] = [("hidden_env", 0), ("strategy", 1)]
    parents["adequacy"] = [("v", 0), ("hidden_env", 0), ("adequacy", 1)]
    model = DBN.random(variables, parents, rng=rng, concentration=0.7)

    # progress: faster with a strongly negative goal delta (state 0 = approaching fast)
    prog = np.zeros((3, 4, 4))
    for g, rate in enumerate((0.12, 0.05, 0.0)):
        for m in range(4):
            if m < 3:
                prog[g, m, m] = 1 - rate
                prog[g, m, m + 1] = rate
            else:
                prog[g, m, m] = 1.0
    # goal delta: higher speed -> approaching faster
    gd = np.zeros((4, n_env, 3, 3))
    for s in range(4):
        base = np.array([0.1 + 0.25 * s, 0.5, 0.4 - 0.12 * s])
        base = base / base.sum()
        for e in range(n_env):
            for g in range(3):
                row = 0.7 * base + 0.3 * np.eye(3)[g]
                gd[s, e, g] = row / row.sum()
    # status: begin -> normal; end near the goal; fail likelier at high speed
    st = np.zeros((4, n_state, 4, 4, 4))
    for m in range(4):
        for h in range(n_state):
            for s in range(4):
                for prev in range(4):
                    p_end = (0.0, 0.0, 0.01, 0.15)[m]
                    p_fail = 0.001 + 0.004 * s * (1 + h % 3)
                    row = np.zeros(4)
                    row[2], row[3] = p_end, p_fail
                    row[1] = 1 - p_end - p_fail
                    if prev >= 2:
                        row = np.eye(4)[prev]
                    st[m, h, s, prev] = row
    if direct:
        # the failure hazard grows with the speed cap and falls with the security distance and
        # the size growing (rows of ended or failed missions stay absorbing)
        sg, sec, cap = (np.arange(LEVELS[n]) for n in ("size_growing", "security_distance", "max_v"))
        factor = ((1.1 - 0.1 * sg)[:, None, None] * (1.3 - 0.3 * sec)[None, :, None]
                  * (0.6 + 0.4 * cap)[None, None, :])
        going = st[:, :, :, :2]  # (m, h, s, prev in begin/normal, 4)
        fail = going[..., 3][:, :, :, None, None, None, :] * factor[None, None, None, :, :, :, None]
        grown = np.broadcast_to(st[:, :, :, None, None, None], (*st.shape[:3], *factor.shape, 4, 4)).copy()
        grown[..., :2, 3] = fail
        grown[..., :2, 1] = 1.0 - grown[..., :2, 2] - fail
        st = grown
    model.set_cpds(transition={"mission_achieved": prog, "goal_delta": gd, "mission_status": st})
    counts = {}
    for name in model.names:
        cpd = model.transition[name]
        rows = rng.gamma(0.6, 30.0, size=cpd.shape[:-1])
        counts[name] = cpd * rows[..., None]
    model.confidence_counts_ = counts
    return model


def belief_particles(model: DBN, n: int, *, rng: np.random.Generator) -> np.ndarray:
    """int64 ``(n, n_vars)``: plausible current states (mission under way, status ``normal``)."""
    out = np.empty((n, len(model.names)), dtype=np.int64)
    for j, name in enumerate(model.names):
        out[:, j] = rng.integers(0, model.cardinality(name), size=n)
    if "mission_status" in model.names:
        out[:, model.index("mission_status")] = model.states("mission_status").index("normal")
    return out
