"""The expert optimizer: demonstrations of problem (5) under H0 and H1 (Section III-A).

``gdbn.datasets.expert`` owns the expert that writes the demonstrations of
datasets D0 and D1, in files named by responsibility:

- :mod:`~gdbn.datasets.expert.planner`: :class:`ExpertPlanner`, the problem
  solver (eq. 7 tours, evasive H1 legs, demonstrations) and its modelling
  choices;
- :mod:`~gdbn.datasets.expert.tangent`: the tangent graph among the jamming
  disks (:func:`tangent_graph`, a networkx graph) and its shortest paths;
- :mod:`~gdbn.datasets.expert.grid`: the grid planner (scipy's csgraph
  Dijkstra, then cost-aware string pulling);
- :mod:`~gdbn.datasets.expert.radio`: the numpy radio field of eqs. (1)-(4)
  and (6) the planner evaluates;
- :mod:`~gdbn.datasets.expert.polyline`: resampling every ``step_m`` metres;
- :mod:`~gdbn.datasets.expert.demonstration`: the :class:`Demonstration`
  record;
- :mod:`~gdbn.datasets.expert.replan`: the expert of dynamic missions,
  which solves problem (5) again whenever a target appears or vanishes;
- :mod:`~gdbn.datasets.expert.knowledge`: what it knew when
  (:class:`KnowledgeEntry`) and the targets that vanished or appeared too
  late to reach.

Every public name imports from ``gdbn.datasets.expert`` as it always did.
"""

from __future__ import annotations

from gdbn.datasets.expert.demonstration import Demonstration
from gdbn.datasets.expert.grid import GridPlanner
from gdbn.datasets.expert.knowledge import KnowledgeEntry
from gdbn.datasets.expert.planner import ExpertPlanner, expert_demonstrations
from gdbn.datasets.expert.polyline import resample_polyline
from gdbn.datasets.expert.tangent import shortest_tangent_path, tangent_graph

__all__ = [
    "Demonstration",
    "ExpertPlanner",
    "GridPlanner",
    "KnowledgeEntry",
    "expert_demonstrations",
    "resample_polyline",
    "shortest_tangent_path",
    "tangent_graph",
]
