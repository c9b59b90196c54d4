"""Dictionary 3, the fitted estimator: signal letters, jammer indicator, jamming detection.

This module owns :class:`SignalDictionary`: a
:class:`~gdbn.models.signal.model.SignalJammerGDBN` (so a :class:`gdbn.GDBN`
whose Pyro model is ``J_t -> letter_t -> x_t -> z_t``) that fits itself on a
demonstration dataset (:meth:`SignalDictionary.fit_dataset`, with the
calibration of the detection threshold on held-out nominal streams), builds
streaming detectors, scores batches of streams and evaluates detection. It
saves and restores itself through the state dict it inherits (kind
``"SignalDictionary"``, its letter level as part ``"gdbn"``, its fitted
scalars; ``docs/design.md``, "State dicts").

References
----------
Krayani et al., Section III-A/B (Dictionary 3, Fig. 4(c)), eq. (18);
``docs/design.md``, "Architecture".
"""

from __future__ import annotations

import json
import numbers
import time
from typing import Any

import numpy as np
import torch

from gdbn._checks import check_is_fitted, check_scalar
from gdbn.gng import GrowingNeuralGas
from gdbn.models.signal.calibration import calibrate_threshold
from gdbn.models.signal.detector import SignalDetector
from gdbn.models.signal.evaluation import evaluate_detection, pad_streams
from gdbn.models.signal.features import KIND_NAMES, signal_features
from gdbn.models.signal.filtering import DetectionBlock, initial_state, run_filter
from gdbn.models.signal.letters import SignalGDBN
from gdbn.models.signal.model import SignalJammerGDBN
from gdbn.models.signal.reference import (
    REFERENCES,
    dataset_reference,
    jammer_free_deviations,
)
from gdbn.models.signal.state import FITTED_SCALARS, GDBN_PARAMS
from gdbn.models.signal.streaming import (
    merge_samples,
    merge_sums,
    statistics_shard,
    vocabulary_shard,
)
from gdbn.models.training import fold_shards, shard_tasks

__all__ = ["SignalDictionary"]

def _check_vocabulary_params(params: Any) -> None:
    # Extra GrowingNeuralGas parameters, checked by the learner's own rules.
    if params is None:
        return
    if not isinstance(params, dict):
        raise TypeError(
            "vocabulary_params must be a dict of GrowingNeuralGas parameters; got "
            f"{type(params).__name__}"
        )
    gng = GrowingNeuralGas()
    valid = gng.get_params(deep=False)
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown GrowingNeuralGas parameters {unknown}; expected some "
            f"of {sorted(valid)}"
        )
    gng.set_params(**params)._check_params()


class SignalDictionary(SignalJammerGDBN):
    """Dictionary 3: signal letters, jammer indicator and jamming detection.

    A :class:`gdbn.GDBN`: its Pyro model (:meth:`model`, :meth:`generate`,
    the base's) has the sites ``J_t``, ``letter_t``, ``x_t``, ``z_t`` of
    :class:`~gdbn.models.signal.model.SignalJammerGDBN`; the base's
    :meth:`filter` / :meth:`abnormality` run the Markov jump particle filter
    on its letter chain, and :meth:`detector` / :meth:`score` the exact
    forward filter of its collapsed model.

    Parameters
    ----------
    max_nominal_letters, max_jammed_letters, max_transition_letters : int
        Vocabulary sizes (see :class:`SignalGDBN`).
    vocabulary_params : dict, optional
        Extra growing-neural-gas parameters.
    concentration : float
        Dirichlet prior of the letter tables (within their support).
    jammer_concentration : float
        Dirichlet prior of ``P(J_t | J_{t-1})``.
    max_vocabulary_samples : int
        Samples per kind seen by the growing neural gas.
    sinr_noise_db : float, optional
        SINR measurement noise; read from the dataset's scenarios if omitted.
    false_alarm_per_km : float
        Target false-detection rate on jammer-free flight, per km.
    persistence : int
        ``k`` consecutive abnormal steps make a detection.
    calibration_fraction : float
        Share of the missions held out of training to calibrate the threshold.
    max_calibration_missions : int
        Cap on the held-out missions.
    diagnostic_power : float
        ``n`` of the diagnostic message ``lambda proportional to D_B^-n``.
    reg_covar : float
        Diagonal regularisation of the covariances.
    random_state : int
        Seed of the split, the subsampling and the vocabularies.
    reference : {"auto", "raw", "nominal"}
        What the letters are learned on (:mod:`~gdbn.models.signal.reference`):
        the measured SINR ``Gamma_t`` ("raw") or its deviation
        ``Delta_t = Gamma_t - Gamma_nominal(x_t)`` from the jammer-free SINR
        at the UAV's position ("nominal"). "auto" picks "nominal" when the
        dataset's world jams physically and "raw" otherwise (the paper's
        world: its bundles are unchanged). :meth:`fit` resolves "auto" to
        "raw" (its streams carry no positions).

    Attributes
    ----------
    gdbn_ : SignalGDBN
        The fitted letter level; its level parameters (``letter_means_``,
        ``table_``, ``jammer_transition_``, ...) read as this dictionary's own.
    threshold_ : float
        Calibrated detection threshold on ``A_t^sig``.
    calibration_ : dict
        How it was calibrated (method, km, onsets, missions).
    train_missions_, calibration_missions_ : list of int
        The split.
    sinr_noise_db_ : float
    step_m_ : float
        Trajectory step (m); a km is ``1000 / step_m_`` steps.
    reference_ : {"raw", "nominal"}
        The resolved reference; :meth:`detector`, :meth:`score` and
        :meth:`evaluate` take the nominal SINR when it is "nominal". A bundle
        saved before the reference existed loads as "raw".

    Notes
    -----
    The jammer indicator ``J_t`` is the training data's ``jammed`` column:
    the UAV is within an active jammer's radius, horizontally (the gate
    ``beta_j`` of eq. (6), :mod:`gdbn.datasets.shards`), in every world. Under
    physical jamming the radius gates no interference (``worlds/physical.toml``
    sets it to 150 m, beyond the region where the SINR floor fails), so
    there ``J_t = 1`` reads "near a jammer", neither "SINR below Gamma_min"
    nor "interference felt". The letters keep that label: "felt interference
    above 3 dB" (``Delta_t < -3`` dB) holds on every step of every flight of
    a physical-world mission with a jammer (0.003 W at 1 km is 5 dB over the
    -60 dBm noise; the noise-free deviation is below -13 dB on all steps of
    seeded missions), so as a step label it has no entries or exits to learn.
    What the detector flags is chosen by its calibration instead: under the
    "nominal" reference the threshold is calibrated on jammer-free flights
    (:func:`~gdbn.models.signal.reference.jammer_free_deviations`), so a
    detection means "a deviation beyond the measurement noise", the issue's
    "interference felt above 3 dB", and an onset far from the disks of a
    jammed mission is a true detection, not a false one. Under "raw" the
    threshold is calibrated, as in the paper's world, on the held-out
    streams with no jammed step.

    References
    ----------
    Krayani et al., Section III-A/B (Dictionary 3, Fig. 4(c)), eq. (18).
    """

    def __init__(
        self,
        *,
        max_nominal_letters: int = 12,
        max_jammed_letters: int = 8,
        max_transition_letters: int = 3,
        vocabulary_params: dict[str, Any] | None = None,
        concentration: float = 1.0,
        jammer_concentration: float = 1.0,
        max_vocabulary_samples: int = 20000,
        sinr_noise_db: float | None = None,
        false_alarm_per_km: float = 0.05,
        persistence: int = 2,
        calibration_fraction: float = 0.2,
        max_calibration_missions: int = 200,
        diagnostic_power: float = 3.0,
        reg_covar: float = 1e-6,
        random_state: int = 0,
        reference: str = "auto",
    ):
        super().__init__(
            max_letters=max_nominal_letters + max_jammed_letters + 2 * max_transition_letters,
            vocabulary_params=vocabulary_params,
            concentration=concentration,
            durations=False,
            reg_covar=reg_covar,
            random_state=random_state,
        )
        self.max_nominal_letters = max_nominal_letters
        self.max_jammed_letters = max_jammed_letters
        self.max_transition_letters = max_transition_letters
        self.jammer_concentration = jammer_concentration
        self.max_vocabulary_samples = max_vocabulary_samples
        self.sinr_noise_db = sinr_noise_db
        self.false_alarm_per_km = false_alarm_per_km
        self.persistence = persistence
        self.calibration_fraction = calibration_fraction
        self.max_calibration_missions = max_calibration_missions
        self.diagnostic_power = diagnostic_power
        self.reference = reference

    # ------------------------------------------------------------- fitting

    def _make_gdbn(self, sinr_noise_db: float) -> SignalGDBN:
        params = {k: getattr(self, k) for k in GDBN_PARAMS}
        return SignalGDBN(sinr_noise_db=sinr_noise_db, **params)

    def _validate_params(self) -> None:
        check_scalar(
            self.false_alarm_per_km, "false_alarm_per_km", numbers.Real, low=0.0, include_low=False
        )
        check_scalar(self.persistence, "persistence", numbers.Integral, low=1)
        check_scalar(
            self.calibration_fraction,
            "calibration_fraction",
            numbers.Real,
            low=0.0,
            high=1.0,
            include_low=False,
            include_high=False,
        )
        check_scalar(
            self.max_calibration_missions, "max_calibration_missions", numbers.Integral, low=1
        )
        check_scalar(
            self.diagnostic_power, "diagnostic_power", numbers.Real, low=0.0, include_low=False
        )
        if self.sinr_noise_db is not None:
            check_scalar(
                self.sinr_noise_db, "sinr_noise_db", numbers.Real, low=0.0, include_low=False
            )
        if not isinstance(self.reference, str) or self.reference not in REFERENCES:
            raise ValueError(
                f"reference must be one of {list(REFERENCES)}; got {self.reference!r}"
            )
        # The letter level's and its learners' own parameters, before any data is read.
        self._make_gdbn(1.0)._validate_params()
        _check_vocabulary_params(self.vocabulary_params)

    def fit(self, sequences: Any, letters: Any = None) -> SignalDictionary:
        """Fit the letter level on ``[sinr_db, jammed]`` streams (no threshold calibration).

        Parameters
        ----------
        sequences : list of array-like of shape (T_k, 2)
            ``[sinr_db, jammed]`` streams, as :meth:`SignalGDBN.fit` takes.
        letters : None
            Not supported (see :meth:`SignalGDBN.fit`).

        Returns
        -------
        SignalDictionary
            ``self`` with ``gdbn_`` fitted (``sinr_noise_db`` defaults to 1 dB
            here); ``threshold_`` is only set by :meth:`fit_dataset`, so pass a
            threshold to :meth:`detector`.
        """
        self._validate_params()
        self.sinr_noise_db_ = float(1.0 if self.sinr_noise_db is None else self.sinr_noise_db)
        self.reference_ = "raw" if self.reference == "auto" else self.reference
        self.gdbn_ = self._make_gdbn(self.sinr_noise_db_).fit(sequences, letters)
        return self

    def fit_dataset(
        self, dataset: Any, mission_ids: Any = None, *, shard_map: Any = None
    ) -> SignalDictionary:
        """Fit on a demonstration dataset, shard by shard, and calibrate the detection threshold.

        The missions (all, or ``mission_ids``) are split with ``random_state``:
        ``calibration_fraction`` of them (at most ``max_calibration_missions``)
        are held out, the rest train the GDBN on both hypotheses' streams:
        ``P_0`` counts the steps with ``J_t = 0`` (the H1 flights, the H0
        flights outside the disks, the exits), ``P_1`` the steps with
        ``J_t = 1`` (the H0 flights inside the disks, entries included), and
        ``P(J_t | J_{t-1})`` the H0 streams only (the nominal flights that
        meet the jammers; the H1 expert avoids them). The threshold is then
        calibrated with :func:`calibrate_threshold` on the held-out missions'
        jammer-free streams (their H1 flights, and any stream with no jammed
        step; under the "nominal" reference, jammer-free flights of the same
        km, whose deviation is the measurement noise) so that
        ``false_alarm_per_km`` bounds the false-detection rate with 90%
        confidence.

        The steps are read one shard at a time, in two passes
        (:mod:`~gdbn.models.signal.streaming`): the first keeps a seeded
        bottom-k sample of every kind for the vocabularies, the second sums
        the tables, letter moments and dynamics. Memory is bounded by a shard
        and the samples, not by the number of missions; the per-shard results
        are merged in shard order, so the fit is the same for any
        ``shard_map`` (``docs/design.md``, "Scale").

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : array-like of int, optional
            Missions to use (e.g. a training split).
        shard_map : callable, optional
            ``shard_map(fn, tasks) -> list`` (see :mod:`gdbn.models.training`);
            None runs the shards inline.

        Returns
        -------
        SignalDictionary
            ``self``, fitted.
        """
        self._validate_params()
        t0 = time.perf_counter()
        shards = [
            dataset.read_shard("missions", i, ["mission_id"]).column(0).to_numpy()
            for i in range(dataset.n_shards)
        ]
        all_ids = np.concatenate(shards).astype(np.int64) if shards else np.zeros(0, np.int64)
        train_ids, cal_ids = self._split_missions(all_ids, mission_ids)
        sinr_noise_db, step_m = self._scenario_constants(dataset)
        self.sinr_noise_db_ = float(
            sinr_noise_db if self.sinr_noise_db is None else self.sinr_noise_db
        )
        self.step_m_ = float(step_m)
        self.reference_ = dataset_reference(self.reference, dataset)
        tasks = [
            {**task, "reference": self.reference_, "train": np.intersect1d(ids, train_ids).tolist(),
             "calibration": np.intersect1d(ids, cal_ids).tolist()}
            for task, ids in zip(shard_tasks(dataset), shards, strict=True)
        ]
        self.gdbn_, first = self._fit_shards(tasks, shard_map)
        nominal = first["nominal"]
        if self.reference_ == "nominal":
            nominal = jammer_free_deviations(first["calibration_lengths"],
                                             self.sinr_noise_db_, int(self.random_state))
        self.fit_seconds_ = time.perf_counter() - t0
        self._calibrate(nominal, cal_ids)
        self.train_missions_ = train_ids.tolist()
        self.calibration_missions_ = cal_ids.tolist()
        self.total_fit_seconds_ = time.perf_counter() - t0
        return self

    def _split_missions(self, mid: np.ndarray, mission_ids: Any) -> tuple[np.ndarray, np.ndarray]:
        # Training and calibration missions, seeded by random_state.
        all_ids = np.unique(mid)
        ids = all_ids if mission_ids is None else np.unique(np.asarray(mission_ids, np.int64))
        unknown = np.setdiff1d(ids, all_ids)
        if unknown.size:
            raise ValueError(
                "mission_ids must be missions of the dataset; got unknown ids "
                f"{unknown[:5].tolist()}"
            )
        if len(ids) < 2:
            raise ValueError(
                f"mission_ids must hold at least 2 missions (training and calibration); got "
                f"{len(ids)}"
            )
        rng = np.random.default_rng([int(self.random_state), 3])
        n_cal = int(round(self.calibration_fraction * len(ids)))
        n_cal = min(max(n_cal, 1), int(self.max_calibration_missions), len(ids) - 1)
        perm = rng.permutation(len(ids))
        return np.sort(ids[perm[n_cal:]]), np.sort(ids[perm[:n_cal]])

    def _fit_shards(
        self, tasks: list[dict[str, Any]], shard_map: Any
    ) -> tuple[SignalGDBN, dict[str, Any]]:
        # Pass 1: kind counts, bottom-k samples, calibration streams; the
        # vocabularies on the merged samples; pass 2: the sums. P(J_t | J_{t-1})
        # from the H0 streams only.
        g = self._make_gdbn(self.sinr_noise_db_)
        seeded = [{**t, "random_state": int(self.random_state),
                   "max_samples": int(self.max_vocabulary_samples)} for t in tasks]
        first = fold_shards(shard_map, vocabulary_shard, seeded, merge_samples)
        if (first["counts"] < 2).any():
            got = ", ".join(f"{k}={c}" for k, c in zip(KIND_NAMES, first["counts"], strict=True))
            raise ValueError(
                "Dictionary 3 needs at least 2 training steps of every kind (streams that "
                f"enter and leave jamming); got {got}"
            )
        vocabs = [g.fit_vocabulary(kind, X) for kind, (_, X) in enumerate(first["samples"])]
        letters = [{"nodes": v.nodes_, "weights": v.feature_weights_} for v in vocabs]
        second = [{"path": t["path"], "shard": t["shard"], "train": t["train"],
                   "reference": t["reference"], "vocabularies": letters} for t in tasks]
        sums = fold_shards(shard_map, statistics_shard, second, merge_sums)
        return g.fit_statistics(vocabs, sums), first

    def _calibrate(self, nominal: list[np.ndarray], cal_ids: np.ndarray) -> None:
        # Held-out jammer-free streams, padded with NaN into one batch.
        if not nominal:
            raise ValueError("the calibration missions have no jammer-free stream to calibrate on")
        self.threshold_ = float("nan")
        # The streams are already in the reference (deviations under "nominal").
        abnormality = self._score_signal(pad_streams(nominal), float("nan")).abnormality
        km = sum(len(s) for s in nominal) * self.step_m_ / 1000.0
        calib = calibrate_threshold(abnormality, self.persistence, self.false_alarm_per_km, km)
        calib.update(n_streams=len(nominal), n_missions=len(cal_ids))
        if self.reference_ == "nominal":
            calib["streams"] = "measurement noise"  # raw: the held-out jammer-free streams
        self.threshold_ = calib["threshold"]
        self.calibration_ = calib

    @staticmethod
    def _scenario_constants(dataset: Any) -> tuple[float, float]:
        # The measurement noise and the step length of the dataset's scenarios
        # (the generator gives every mission the same ones).
        # (the first shard's first mission: the whole table is K JSON strings)
        table = dataset.read_shard("missions", 0, ["scenario_json"])
        scen = json.loads(table.column("scenario_json")[0].as_py())
        noise = float(scen.get("channel", {}).get("sinr_noise_db", 1.0))
        step = float(scen.get("uav", {}).get("step_m", 1.0))
        return noise, step

    # --------------------------------------------------------------- state

    #: Stored in ``config["fitted"]`` beside the letter level (part ``"gdbn"``)
    #: by the inherited :meth:`state_dict` / :meth:`from_state_dict`.
    state_scalars = FITTED_SCALARS

    @classmethod
    def from_state_dict(cls, arrays: dict[str, Any], config: dict[str, Any]) -> SignalDictionary:
        """Rebuild from :meth:`state_dict` output; a bundle without a reference loads as "raw".

        Parameters
        ----------
        arrays : dict of str to Tensor
        config : dict

        Returns
        -------
        SignalDictionary
        """
        fitted = config.get("fitted") if isinstance(config, dict) else None
        if isinstance(fitted, dict) and "reference" not in fitted:
            # Saved before the reference existed: those letters are on the raw SINR.
            config = {**config, "fitted": {**fitted, "reference": "raw"}}
        return super().from_state_dict(arrays, config)

    # -------------------------------------------------------------- queries

    def features(self, sinr_db: Any) -> torch.Tensor:
        """``[Gamma_t, dGamma_t]`` of a SINR stream, Tensor of shape (T, 2)."""
        return torch.from_numpy(signal_features(sinr_db))

    def diagnostic_message(self, observations: Any) -> torch.Tensor:
        """``lambda(S)`` of generalized observations (..., 2), shape (..., K)."""
        check_is_fitted(self, ["gdbn_"])
        return self.gdbn_.diagnostic_message(observations, self.diagnostic_power)

    def detector(
        self,
        threshold: float | None = None,
        persistence: int | None = None,
        *,
        n_particles: int | None = None,
        seed: int = 0,
    ) -> SignalDetector:
        """Build a fresh streaming detector.

        Parameters
        ----------
        threshold : float, optional
            Defaults to the calibrated ``threshold_``.
        persistence : int, optional
            Defaults to ``persistence``.
        n_particles : int, optional
            Accepted for the interface of particle detectors and only
            validated: the detector filters the letter level exactly (the
            limit of infinitely many particles), at a cost independent of it.
        seed : int
            Accepted likewise: the exact detector is deterministic.

        Returns
        -------
        SignalDetector
        """
        check_is_fitted(self, ["gdbn_"] if threshold is not None else ["gdbn_", "threshold_"])
        if n_particles is not None:
            check_scalar(n_particles, "n_particles", numbers.Integral, low=1)
        check_scalar(seed, "seed", numbers.Integral, low=0)
        return SignalDetector(
            self.gdbn_,
            self.threshold_ if threshold is None else threshold,
            self.persistence if persistence is None else persistence,
            self.diagnostic_power,
            reference=getattr(self, "reference_", "raw"),
        )

    def score(
        self, sinr_db: Any, threshold: float | None = None, *, nominal_db: Any = None
    ) -> DetectionBlock:
        """Run the detector over many streams at once (batched along streams).

        Parameters
        ----------
        sinr_db : array-like of shape (T,) or (B, T)
            Measured SINR streams, NaN-padded to a common length (NaN = dropout).
        threshold : float, optional
            Defaults to ``threshold_``.
        nominal_db : array-like of the shape of ``sinr_db``, optional
            The nominal SINR at every step; required when ``reference_`` is
            "nominal" (the streams scored are ``sinr_db - nominal_db``),
            ignored under "raw".

        Returns
        -------
        DetectionBlock
            Fields of the input's shape; identical to stepping a
            :class:`SignalDetector` through each stream.
        """
        check_is_fitted(self, ["gdbn_"])
        g = np.asarray(sinr_db, dtype=np.float64)
        if g.ndim not in (1, 2):
            raise ValueError(f"sinr_db must have shape (T,) or (B, T); got {np.shape(sinr_db)}")
        if getattr(self, "reference_", "raw") == "nominal":
            if nominal_db is None:
                raise ValueError(
                    "nominal_db must be given (shape of sinr_db) for a dictionary trained on "
                    "the 'nominal' reference; got None"
                )
            nom = np.asarray(nominal_db, dtype=np.float64)
            if nom.shape != g.shape:
                raise ValueError(
                    f"nominal_db must have the shape of sinr_db {g.shape}; got {nom.shape}"
                )
            g = g - nom
        thr = getattr(self, "threshold_", float("nan")) if threshold is None else threshold
        block = self._score_signal(np.atleast_2d(g), float(thr))
        return DetectionBlock(*(a[0] for a in block)) if g.ndim == 1 else block

    def _score_signal(self, g: np.ndarray, thr: float) -> DetectionBlock:
        # The batched filter over (B, T) streams already in the reference.
        core = self.gdbn_._core(self.diagnostic_power)
        parts = []
        # Groups of streams bound the work arrays (streams x 256 steps x K).
        for start in range(0, g.shape[0], 256):
            rows = g[start : start + 256]
            block, _ = run_filter(
                core, initial_state(core, rows.shape[0]), rows, thr, int(self.persistence)
            )
            parts.append(block)
        return DetectionBlock(*(np.concatenate(f, axis=0) for f in zip(*parts, strict=True)))

    def evaluate(self, dataset: Any, mission_ids: Any = None) -> dict[str, Any]:
        """Measure detection on (held-out) missions of a dataset.

        See :func:`~gdbn.models.signal.evaluation.evaluate_detection` for the
        figures (AUCs on the H1 legs, delays, false detections per km).

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : array-like of int, optional

        Returns
        -------
        dict
        """
        check_is_fitted(self, ["gdbn_", "threshold_"])
        return evaluate_detection(self, dataset, mission_ids)

    def __repr__(self) -> str:
        K = getattr(getattr(self, "gdbn_", None), "n_letters_", None)
        return f"{type(self).__name__}(n_letters_={K}, persistence={self.persistence})"
