"""The deep-RL baselines in an evaluation suite: which bundle flies ``ppo`` and ``dqn``.

This module owns how ``gdbn evaluate`` finds and flies the PPO/DQN columns:
:func:`resolve_rl_bundles` merges the suite's ``[rl]`` table with the
``--rl-model POLICY=DIR`` overrides, refuses a suite that flies a learned
policy without a bundle (naming the option), checks each bundle's manifest
and fingerprints it (so a resumed evaluation never mixes two trainings);
:func:`fly_rl_task` flies one scenario in a worker with the bundle loaded
once per process. The policies themselves are :class:`~gdbn.inference.rl.flight.RlPolicy`
(docs/design.md, "Architecture").
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from gdbn.inference.evaluation_suite import RL_POLICIES, EvaluationError

__all__ = ["fly_rl_task", "resolve_rl_bundles"]

_CACHE: dict[tuple[str, str], Any] = {}


def resolve_rl_bundles(
    suite, overrides: dict[str, str | os.PathLike[str]] | None = None
) -> dict[str, dict[str, Any]]:
    """Return, per learned policy the suite flies, its bundle directory and manifest digest.

    Parameters
    ----------
    suite : Suite
        Its ``rl`` table maps ``ppo``/``dqn`` to a bundle directory (relative
        to the suite's folder).
    overrides : dict, optional
        ``{"ppo": DIR, ...}`` from ``--rl-model``; they win over the suite's.

    Returns
    -------
    dict
        ``policy -> {"dir": str (absolute), "manifest_sha256": str, "timesteps": int,
        "training": dict}`` for every policy of ``RL_POLICIES`` the suite flies.

    Raises
    ------
    EvaluationError
        An override for an unknown policy, a flown learned policy without a
        bundle, or a directory that is not a bundle of that algorithm.
    """
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(RL_POLICIES))
    if unknown:
        raise EvaluationError(
            f"--rl-model: expected POLICY=DIR with POLICY one of {list(RL_POLICIES)}, "
            f"got {unknown}"
        )
    out = {}
    for policy in RL_POLICIES:
        if policy not in suite.policies:
            continue
        if policy in overrides:
            directory = Path(overrides[policy])
        elif policy in suite.rl:
            directory = Path(suite.base_dir) / suite.rl[policy]
        else:
            raise EvaluationError(
                f"--rl-model: required, the suite flies {policy!r} (a bundle written by "
                f"`gdbn rl train --algo {policy}`); pass --rl-model {policy}=DIR or set "
                f"[rl] {policy} = \"DIR\" in the suite"
            )
        out[policy] = _describe(policy, directory.resolve())
    return out


def _describe(policy: str, directory: Path) -> dict[str, Any]:
    from gdbn.inference.rl.bundle import RlBundleError, read_manifest

    try:
        manifest = read_manifest(directory, policy)
        digest = hashlib.sha256((directory / "manifest.json").read_bytes()).hexdigest()
    except (RlBundleError, OSError) as exc:
        raise EvaluationError(f"--rl-model: {policy}: {exc}") from None
    return {"dir": str(directory), "manifest_sha256": digest,
            "timesteps": int(manifest["timesteps"]), "training": manifest["training"]}


def load_policy(policy: str, directory: str):
    """Return the :class:`RlPolicy` of ``directory``, loaded once per process."""
    key = (policy, directory)
    if key not in _CACHE:
        from gdbn.inference.rl.flight import RlPolicy

        _CACHE[key] = RlPolicy.load(directory, policy)
    return _CACHE[key]


def fly_rl_task(task: dict[str, Any], scenario) -> Any:
    """Fly ``scenario`` with the bundle the task names (``task["rl_dirs"][policy]``).

    Returns
    -------
    RunRecord
    """
    policy = task["policy"]
    return load_policy(policy, task["rl_dirs"][policy]).fly(scenario)
