"""The navigation variables: one place that names them, groups them and says how each is built.

The navigation model observes 19 variables at 2.5 Hz (paper §2.2), in four functional sets
(§2.3):

- ``parameters`` (5, chosen by the controller, no parents): ``size_growing``,
  ``security_distance``, ``max_v``, ``max_w``, ``linearity`` -- the values in force, kept as
  their levels;
- ``environment`` (5): ``cluttering``, ``obstacle_angle``, ``obstacle_distance``, ``segments``,
  ``valleys``;
- ``robot`` (4): ``v``, ``w`` (window means), ``dv``, ``dw`` (window maxima of the change);
- ``mission`` (5): ``goal_delta`` (change of the distance to the goal), ``mission_achieved``
  (in a few steps per run), ``mission_status``, ``strategy`` (ND situation), ``adequacy``
  (the operator's label).

Two hidden variables (§2.3, Figure 3) complete the model: :data:`HIDDEN_ENV` compresses the
environment, :data:`HIDDEN_STATE` abstracts the robot state and its mission.

Each observed variable has a *kind* that fixes how :mod:`dbnlab.features.discretise` turns its
feature into states:

- ``"levels"``: a column with at most :data:`MAX_LEVELS` distinct values keeps them as states
  (the control parameters);
- ``"kmeans"``: a scalar, clustered by 1-D k-means into 3-6 ordered states ``q0`` (low) ..
  ``qK`` (high) -- or kept as levels when the training data has at most :data:`MAX_LEVELS`
  distinct values (small counts such as ``valleys``);
- ``"steps"``: fixed bins of a fraction (``mission_achieved``);
- ``"categorical"``: a fixed, ordered state set.
"""

from __future__ import annotations

import dataclasses

from dbnlab.rawlog import ADEQUACIES, ND_SITUATIONS, STATUSES

MAX_LEVELS: int = 6
"""A numeric column with at most this many distinct values keeps its values as states."""

MISSION_STEPS: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
"""Bin edges of ``mission_achieved`` (fraction of the path done): ten steps of 10 % per run.
With four quarters the model could not tell how near the goal a quarter ends, and the decision
network's projections of arrival -- the efficient behaviour's only reward -- hardly depended on
the speed (efficient navigations took 49.5 s against 36-42 s with ten steps, on the test maps)."""

MISSION_STATES: tuple[str, ...] = tuple(f"{10 * i}-{10 * (i + 1)}%" for i in range(10))

GROUPS: tuple[str, ...] = ("parameters", "environment", "robot", "mission")
"""The four functional sets of §2.3, in the order of the model's variables."""


@dataclasses.dataclass(frozen=True)
class NavigationVariable:
    """One observed navigation variable.

    ``states`` is the fixed state set of ``categorical`` and ``steps`` variables (empty for the
    others: their states come from the fitted discretiser). ``unit`` is the unit of the
    continuous feature behind it.
    """

    name: str
    group: str
    kind: str
    description: str
    unit: str = ""
    states: tuple[str, ...] = ()


VARIABLES: tuple[NavigationVariable, ...] = (
    # -- parameters (the raw log's parameter columns, values in force at the tick)
    NavigationVariable("size_growing", "parameters", "levels", "robot radius inflation", "m"),
    NavigationVariable("security_distance", "parameters", "levels", "security distance", "m"),
    NavigationVariable("max_v", "parameters", "levels", "maximum linear speed", "m/s"),
    NavigationVariable("max_w", "parameters", "levels", "maximum angular speed", "rad/s"),
    NavigationVariable("linearity", "parameters", "levels", "linearity factor (v-w coupling)", "1"),
    # -- environment (from the laser scan and ND)
    NavigationVariable(
        "cluttering", "environment", "kmeans",
        "weighted closeness of the nearest obstacles per sector, heavier in front (0 open, 1 touching)", "1",
    ),
    NavigationVariable(
        "obstacle_angle", "environment", "kmeans",
        "bearing of the nearest obstacle in the robot frame (0 ahead, + left)", "rad",
    ),
    NavigationVariable("obstacle_distance", "environment", "kmeans", "distance to the nearest obstacle", "m"),
    NavigationVariable("segments", "environment", "kmeans", "line segments in the scan (split-and-merge)", "1"),
    NavigationVariable("valleys", "environment", "kmeans", "passable regions ND sees (window mode)", "1"),
    # -- robot
    NavigationVariable("v", "robot", "kmeans", "linear speed, window mean", "m/s"),
    NavigationVariable("w", "robot", "kmeans", "angular speed, window mean", "rad/s"),
    NavigationVariable("dv", "robot", "kmeans", "linear acceleration, window maximum of |change|", "m/s^2"),
    NavigationVariable("dw", "robot", "kmeans", "angular acceleration, window maximum of |change|", "rad/s^2"),
    # -- mission
    NavigationVariable(
        "goal_delta", "mission", "kmeans",
        "rate of change of the path length to the goal, window mean (negative: approaching)", "m/s",
    ),
    NavigationVariable(
        "mission_achieved", "mission", "steps",
        "fraction of the initial path done so far (running maximum), in ten steps", "1", MISSION_STATES,
    ),
    NavigationVariable("mission_status", "mission", "categorical", "mission status", "", STATUSES),
    NavigationVariable("strategy", "mission", "categorical", "ND situation in use (window mode)", "", ND_SITUATIONS),
    NavigationVariable("adequacy", "mission", "categorical", "operator's human adequacy label", "", ADEQUACIES),
)
"""The 19 observed variables, in model order (parameters, environment, robot, mission)."""

BY_NAME: dict[str, NavigationVariable] = {v.name: v for v in VARIABLES}

OBSERVED: tuple[str, ...] = tuple(v.name for v in VARIABLES)
"""Names of the 19 observed variables, in model order."""

GROUP_MEMBERS: dict[str, tuple[str, ...]] = {
    g: tuple(v.name for v in VARIABLES if v.group == g) for g in GROUPS
}
"""``{group: variable names}`` for the four functional sets."""

PARAMETERS: tuple[str, ...] = GROUP_MEMBERS["parameters"]
ENVIRONMENT: tuple[str, ...] = GROUP_MEMBERS["environment"]
ROBOT: tuple[str, ...] = GROUP_MEMBERS["robot"]
MISSION: tuple[str, ...] = GROUP_MEMBERS["mission"]

HIDDEN_ENV: str = "hidden_env"
"""Hidden variable compressing the environment (Figure 3a)."""

HIDDEN_STATE: str = "hidden_state"
"""Hidden variable abstracting the robot state and its mission (Figure 3b)."""

HIDDEN: tuple[str, ...] = (HIDDEN_ENV, HIDDEN_STATE)

FEATURE_COLUMNS: tuple[str, ...] = ("run", "t", *OBSERVED)
"""Columns of :func:`dbnlab.features.extract.compute_features` (continuous features, categorical
columns as strings) and of the discrete dataset (state names)."""


def group_of(name: str) -> str:
    """The functional set of a variable (``"hidden"`` for the two hidden variables)."""
    if name in HIDDEN:
        return "hidden"
    from dbnlab.errors import ModelError

    try:
        return BY_NAME[name].group
    except KeyError:
        raise ModelError(f"unknown navigation variable {name!r}; known: {list(OBSERVED) + list(HIDDEN)}") from None
