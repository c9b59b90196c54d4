"""Online inference over a fitted world model: the agents, their baselines and evaluation.

This package owns everything that flies a mission or scores flights:

- the active-inference agent, the subpackage :mod:`gdbn.inference.agent`
  (the estimator, its online loop ``step`` and the flight's typed records,
  the belief, planning, legs, pricing and information modules);
- jammer localisation and posterior diagnostics
  (:mod:`~gdbn.inference.localisation`, :mod:`~gdbn.inference.diagnostics`);
- the baselines: :mod:`~gdbn.inference.baselines` (expert, jammer-unaware)
  and the Q-learning agent, :mod:`gdbn.inference.qlearning` (the estimator)
  with :mod:`~gdbn.inference.qlearning_env` (the mission model),
  :mod:`~gdbn.inference.qlearning_episode` (the learner) and
  :mod:`~gdbn.inference.qlearning_tuning`;
- run records (:mod:`~gdbn.inference.records`) and their plots;
- evaluation suites, :mod:`gdbn.inference.evaluation` (running them), with
  :mod:`~gdbn.inference.evaluation_suite`, :mod:`~gdbn.inference.evaluation_results`,
  :mod:`~gdbn.inference.evaluation_summary` and :mod:`~gdbn.inference.evaluation_plots`.

Nothing is imported here, so importing one module does not load torch-heavy others.
"""
