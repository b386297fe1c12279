"""Rewards of the dynamic decision network (paper §4, §4.1, §5.2).

A learned DBN becomes a DDN by two additions: rewards on the values of some variables, and a set
of *controllable* variables whose values the decision layer chooses (the model's roots: the five
controller parameters). Nothing else changes; the CPDs are used as learned.

A :class:`Reward` pays ``value`` either at every step the variable is in ``state``
(``on="value"``) or at every transition into ``state`` from another state (``on="enter"``; for an
absorbing state such as the mission's *end* this is "once, when it happens"). An
:class:`Objective` gathers rewards and a per-step discount factor: a projected trajectory
``x_0`` (the current belief particle), ``x_1 .. x_K`` (K steps until death or the horizon) is worth

    U = sum_{k=1..K} discount^(k-1) * sum_rewards r(x_k, x_{k-1})

so the first projected transition is undiscounted. A particle *dies* when the mission status
reaches one of the terminal states (``end`` or ``fail``); nothing is collected after that.

The behaviour presets of Table 2 (:func:`preset`):

- ``efficient``: +1 on entering ``mission_status = end``; only the discount makes a quicker
  success worth more (§5.2).
- ``friendly``: the same reward (+1) on success and on every step with ``adequacy = good``, the
  opposite (-1) on every step with ``adequacy = aggressive``.
- ``mixed``: +10^6 once on success, +1 per step ``good``, -1 per step ``aggressive`` or ``shy``:
  success incommensurably above comfort, a two-level criterion by plain summation ("the
  controller first chooses successful behaviors, and among these, the most human friendly
  ones"); the success reward is level 0 and the comfort rewards level 1, so that Monte Carlo
  noise on the 10^6 term (far larger than any comfort difference) cannot drown the second level.
  The success reward is not discounted (:attr:`Objective.undiscounted_levels`): discounted, 10^6
  times the gain of arriving a step sooner outweighs every comfort reward of a navigation, and
  the criterion becomes efficient's with comfort as a tie-break. On the train maps (48
  navigations, seed 12, the report's model) the discounted form drove like efficient (94 %
  success in 41.8 s, 13.3 s aggressive per navigation; efficient: 96 % in 41.8 s, 13.2 s), the
  undiscounted one succeeded in 98 % in 85.5 s with 5.1 s aggressive: the paper's pattern
  (mixed with efficient's success at friendly's time).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from dbnlab.checks import require_int, require_real
from dbnlab.errors import ModelError, ParameterError

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

STATUS_VARIABLE = "mission_status"
"""Name of the mission status variable of the navigation model."""
ADEQUACY_VARIABLE = "adequacy"
"""Name of the human adequacy variable of the navigation model."""
SUCCESS_STATE = "end"
FAILURE_STATE = "fail"
TERMINAL_STATES: tuple[str, ...] = (SUCCESS_STATE, FAILURE_STATE)

DEFAULT_DISCOUNT = 0.975
"""Per model step (0.4 s): a reward 10 s ahead counts ~53 %. The discount says how much risk a
second saved is worth, and it is chosen on what the efficient objective asks for, measured
without a model: the smallest discount at which the objective, evaluated on the simulator's
static sweep of the train maps (``docs/sweep.csv``, every set held for whole navigations;
:func:`dbnlab.decision.calibration.objective_optimum`), prefers a set that never failed there.
At 0.97 it prefers a 1.2 m/s set that succeeded in 2 of 4 navigations (25.0 s) to the best
static set (4 of 4, 34.8 s); from 0.975 on, the best static set. Checked with the report's
model on the train maps (24 efficient navigations, seed 12) and on 8 fresh maps of the
generator (``dbnlab maps --n 8 --seed 777``, 32 navigations, seed 31): 0.975 succeeded in
95.8 % and 100 % in 43.3 s and 44.4 s, 0.97 in 83.3 % and 87.5 % in 41.9 s and 40.4 s
(hand-tuned on the fresh maps: 90.6 % in 50.1 s); friendly and mixed at 0.975 on the fresh
maps: 100 % each, 3.9 s and 4.7 s aggressive per navigation. The report's discount was 0.97
before, chosen on efficient's success on the same maps with models learned for the
comparison (92 % of 88 navigations in 41.1 s; 0.98: 90.6 % of the 32 fresh-map navigations
in 45.4 s); the test maps had been run with it (docs/findings.md, *The discount*)."""

ON_KINDS = ("value", "enter")


def require_discount(value: Any, what: str) -> float:
    """``value`` as a float when it is a discount per step, in (0, 1]; else a
    :class:`ParameterError` naming ``what``."""
    discount = require_real(value, what)
    if not 0.0 < discount <= 1.0:
        raise ParameterError(f"{what} must be in (0, 1], got {value!r}")
    return discount


@dataclasses.dataclass(frozen=True)
class Reward:
    """``value`` paid when ``variable`` is in ``state`` (``on="value"``, every step) or enters it
    from another state (``on="enter"``). ``level``: priority class of the reward (0 first, see
    :class:`Objective`)."""

    variable: str
    state: str
    value: float
    on: str = "value"
    level: int = 0

    def __post_init__(self) -> None:
        where = f"reward on {self.variable}={self.state}"
        if self.on not in ON_KINDS:
            raise ParameterError(f"{where}: on must be one of {ON_KINDS}, got {self.on!r}")
        object.__setattr__(self, "value", require_real(self.value, f"{where}: value"))
        object.__setattr__(self, "level", require_int(self.level, f"{where}: level", minimum=0))


@dataclasses.dataclass(frozen=True)
class Objective:
    """Rewards, a per-step discount in (0, 1], and the variable whose terminal states end a
    projected particle.

    Rewards of several ``level`` values make *priority classes* (§5.2: a success reward
    "incommensurably higher" than the comfort rewards): the utility is still their plain sum,
    and the decision compares candidates level by level, treating level-0 utilities that differ
    by less than their Monte Carlo error as equal (see :func:`dbnlab.decision.ddn.choose`).
    The rewards of the ``undiscounted_levels`` count at full value at every step (a success
    reward there is worth the probability of success within the horizon, whenever it comes).
    """

    name: str
    rewards: tuple[Reward, ...]
    discount: float = DEFAULT_DISCOUNT
    status_variable: str = STATUS_VARIABLE
    terminal_states: tuple[str, ...] = TERMINAL_STATES
    failure_state: str = FAILURE_STATE
    undiscounted_levels: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        where = f"objective {self.name!r}"
        if isinstance(self.rewards, Reward) or not all(isinstance(r, Reward) for r in self.rewards):
            raise ParameterError(f"{where}: rewards must be a sequence of Reward objects, got {self.rewards!r}")
        for field in ("terminal_states", "undiscounted_levels"):
            if isinstance(getattr(self, field), str | bytes):
                raise ParameterError(f"{where}: {field} must be a sequence, got {getattr(self, field)!r}")
        object.__setattr__(self, "rewards", tuple(self.rewards))
        object.__setattr__(self, "terminal_states", tuple(self.terminal_states))
        object.__setattr__(self, "undiscounted_levels", tuple(
            require_int(lv, f"{where}: undiscounted level") for lv in self.undiscounted_levels))
        object.__setattr__(self, "discount", require_discount(self.discount, f"{where}: discount"))
        bad = [lv for lv in self.undiscounted_levels if not 0 <= lv < self.n_levels]
        if bad:
            raise ParameterError(f"objective {self.name!r}: undiscounted levels {bad} are not among its "
                                 f"reward levels 0..{self.n_levels - 1}")
        if self.failure_state not in self.terminal_states:
            raise ParameterError(
                f"objective {self.name!r}: failure state {self.failure_state!r} is not among the "
                f"terminal states {list(self.terminal_states)}"
            )

    @property
    def n_levels(self) -> int:
        return 1 + max((int(r.level) for r in self.rewards), default=0)

    @property
    def variables(self) -> tuple[str, ...]:
        """The variables that carry a reward, in first-mention order."""
        return tuple(dict.fromkeys(r.variable for r in self.rewards))

    def compile(self, model: DBN) -> CompiledObjective:
        """Reward tables indexed by state, checked against ``model``'s variables and states."""
        def state_index(var: str, state: str, what: str) -> int:
            if var not in model.names:
                raise ModelError(f"objective {self.name!r}: {what} variable {var!r} is not in the model")
            states = model.states(var)
            if state not in states:
                raise ModelError(
                    f"objective {self.name!r}: {what} {var}={state!r} is not a state of {var!r} "
                    f"(states {list(states)})"
                )
            return states.index(state)

        names = self.variables
        for var in (*names, self.status_variable):
            if var not in model.names:
                raise ModelError(
                    f"objective {self.name!r}: variable {var!r} is not in the model "
                    f"(variables {list(model.names)})"
                )
        keys = list(dict.fromkeys((r.variable, int(r.level)) for r in self.rewards))
        value_tables = [np.zeros(model.cardinality(v)) for v, _ in keys]
        enter_tables = [np.zeros(model.cardinality(v)) for v, _ in keys]
        for r in self.rewards:
            k = keys.index((r.variable, int(r.level)))
            table = value_tables[k] if r.on == "value" else enter_tables[k]
            table[state_index(r.variable, r.state, "reward")] += float(r.value)
        terminal = np.zeros(model.cardinality(self.status_variable), dtype=bool)
        for s in self.terminal_states:
            terminal[state_index(self.status_variable, s, "terminal")] = True
        failure = state_index(self.status_variable, self.failure_state, "failure")
        return CompiledObjective(
            objective=self,
            indices=tuple(model.index(v) for v, _ in keys),
            levels=tuple(lv for _, lv in keys),
            n_levels=self.n_levels,
            value_tables=tuple(value_tables),
            enter_tables=tuple(enter_tables),
            status_index=model.index(self.status_variable),
            terminal=terminal,
            failure=failure,
        )


@dataclasses.dataclass(frozen=True)
class CompiledObjective:
    """An :class:`Objective` bound to a model: ``value_tables[i][s]``, ``enter_tables[i][s]``
    for the reward variable ``indices[i]`` at priority ``levels[i]``; ``terminal[s]`` for the
    status variable."""

    objective: Objective
    indices: tuple[int, ...]
    levels: tuple[int, ...]
    n_levels: int
    value_tables: tuple[np.ndarray, ...]
    enter_tables: tuple[np.ndarray, ...]
    status_index: int
    terminal: np.ndarray
    failure: int

    @property
    def discount(self) -> float:
        return float(self.objective.discount)

    @property
    def level_discounts(self) -> np.ndarray:
        """``(n_levels,)`` per-step discount of each priority level (1 for the undiscounted ones)."""
        d = np.full(self.n_levels, self.discount)
        d[list(self.objective.undiscounted_levels)] = 1.0
        return d

    def level_weights(self, horizon: int) -> np.ndarray:
        """``(n_levels, horizon)``: the weight of step k's reward per level, discount ** k as
        repeated products."""
        w = np.ones((self.n_levels, int(horizon)))
        if horizon > 1:
            w[:, 1:] = np.cumprod(np.repeat(self.level_discounts[:, None], horizon - 1, axis=1), axis=1)
        return w

    def step_reward(self, new: np.ndarray, old: np.ndarray) -> np.ndarray:
        """Reward of the transitions ``old -> new`` per priority level; both ``(n_vars, M)``
        state indices; returns ``(n_levels, M)``."""
        out = np.zeros((self.n_levels, new.shape[1]))
        for i, lv, vt, et in zip(self.indices, self.levels, self.value_tables, self.enter_tables):
            if vt.any():
                out[lv] += vt[new[i]]
            if et.any():
                out[lv] += et[new[i]] * (new[i] != old[i])
        return out


def trajectory_utility(model: DBN, objective: Objective, trajectory: np.ndarray) -> float:
    """Discounted utility of one trajectory, ``(K + 1, n_vars)`` state indices in
    ``model.names`` order, row 0 the starting state. Stops at the first terminal status (the
    particle's death); rows after it are ignored."""
    comp = objective.compile(model)
    traj = np.asarray(trajectory, dtype=np.int64)
    if traj.ndim != 2 or traj.shape[1] != len(model.names):
        raise ParameterError(f"trajectory must have shape (K + 1, {len(model.names)}), got {traj.shape}")
    total = 0.0
    weight = np.ones(comp.n_levels)
    discounts = comp.level_discounts
    for k in range(1, traj.shape[0]):
        new = traj[k][:, None]
        old = traj[k - 1][:, None]
        total += float((weight * comp.step_reward(new, old)[:, 0]).sum())
        weight = weight * discounts
        if comp.terminal[traj[k, comp.status_index]]:
            break
    return total


BEHAVIOUR_PRESETS: tuple[str, ...] = ("efficient", "friendly", "mixed")


def preset(name: str, *, discount: float = DEFAULT_DISCOUNT) -> Objective:
    """The objective of a Table 2 behaviour: ``efficient``, ``friendly`` or ``mixed``."""
    s, a = STATUS_VARIABLE, ADEQUACY_VARIABLE
    table: dict[str, Sequence[Reward]] = {
        "efficient": (Reward(s, SUCCESS_STATE, 1.0, on="enter"),),
        "friendly": (
            Reward(s, SUCCESS_STATE, 1.0, on="enter"),
            Reward(a, "good", 1.0),
            Reward(a, "aggressive", -1.0),
        ),
        "mixed": (
            Reward(s, SUCCESS_STATE, 1e6, on="enter", level=0),
            Reward(a, "good", 1.0, level=1),
            Reward(a, "aggressive", -1.0, level=1),
            Reward(a, "shy", -1.0, level=1),
        ),
    }
    if name not in table:
        raise ParameterError(f"unknown behaviour preset {name!r}; choose one of {list(table)}")
    # mixed: the success level counts the probability of success, not how soon (module docstring)
    return Objective(name, tuple(table[name]), discount=discount,
                     undiscounted_levels=(0,) if name == "mixed" else ())
