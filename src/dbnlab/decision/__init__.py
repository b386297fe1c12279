"""dbnlab.decision: the learned DBN used as a dynamic decision network (paper §4, §5.2).

- :mod:`~dbnlab.decision.rewards`: rewards on variable values and on transitions into them,
  priority levels, the discount, the behaviour presets (efficient, friendly, mixed);
- :mod:`~dbnlab.decision.projection`: Algorithm 4's projection of belief particles under every
  candidate decision, vectorised over candidates x particles, with the plain-loop reference;
- :mod:`~dbnlab.decision.ddn`: confidence classes (§4.3) and the choice of a decision;
- :mod:`~dbnlab.decision.controller`: the online controller, a parameter schedule that sees only
  the raw-log rows, the saved model and its discretisers;
- :mod:`~dbnlab.decision.behaviors`: Table 2 (every behaviour on every map x run, in parallel);
- :mod:`~dbnlab.decision.calibration`: the model's projected failure of each static set beside
  the simulator's measured failure (is the risk Algorithm 4 weighs right?);
- :mod:`~dbnlab.decision.recording`, :mod:`~dbnlab.decision.plots`: recordings and figures;
- :mod:`~dbnlab.decision.synthetic`: a navigation-shaped random model for tests and benchmarks.
"""

from dbnlab.decision.controller import DDNSchedule, DecisionSettings
from dbnlab.decision.ddn import ConfidenceClasses, Decision, DecisionMaker, choose
from dbnlab.decision.projection import CompiledModel, Projection, project, project_reference
from dbnlab.decision.rewards import Objective, Reward, preset, trajectory_utility

__all__ = [
    "CompiledModel",
    "ConfidenceClasses",
    "DDNSchedule",
    "Decision",
    "DecisionMaker",
    "DecisionSettings",
    "Objective",
    "Projection",
    "Reward",
    "choose",
    "preset",
    "project",
    "project_reference",
    "trajectory_utility",
]
