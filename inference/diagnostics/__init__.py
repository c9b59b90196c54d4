"""Diagnostics of a flown mission's jammer posterior: ArviZ export, weight checks, pair plots.

This package owns what a user needs to trust a run's jammer posterior:
:func:`to_inference_data` (equal-weight draws in ``posterior``, the weighted
particles with their log-weights in ``weighted_posterior``; ArviZ 0.x and
1.x), :func:`posterior_summary` and :func:`pareto_khat` (weighted moments,
ESS ``1 / sum w^2``, the PSIS k-hat fitted by Pyro), and the per-jammer pair
plots (:func:`write_pair_plots`). Files: ``weights`` (reading the record,
weight diagnostics), ``export`` (the ArviZ converter), ``pair_plot``.
"""

from gdbn.inference.diagnostics.export import (
    arviz_major,
    equal_weight_indices,
    inference_data_groups,
    to_inference_data,
    trackers_to_inference_data,
)
from gdbn.inference.diagnostics.pair_plot import pair_plot_path, write_pair_plot, write_pair_plots
from gdbn.inference.diagnostics.weights import (
    PARETO_K_STATUS,
    pareto_khat,
    pareto_khat_status,
    posterior_summary,
)

__all__ = [
    "PARETO_K_STATUS",
    "arviz_major",
    "equal_weight_indices",
    "inference_data_groups",
    "pair_plot_path",
    "pareto_khat",
    "pareto_khat_status",
    "posterior_summary",
    "to_inference_data",
    "trackers_to_inference_data",
    "write_pair_plot",
    "write_pair_plots",
]
