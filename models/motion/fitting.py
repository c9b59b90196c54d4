"""Fitting Dictionary 2: velocity letters, words and tokens from the expert's H1 flights.

This module owns learning the motion dictionary (:class:`FittingMixin`,
mixed into :class:`~gdbn.models.motion.MotionDictionary`): the velocity-letter
GDBN (:class:`~gdbn.models.motion.letters.MotionLetters`) over the
demonstrated velocities, the ``Sigma`` of eq. (14) from the letters'
quantisation error, the representative words of every jammer-type token
(farthest-point sampling per lateral-offset bin) and the token prior of
eq. (13). Equation numbers as in ``docs/design.md``, "Equation numbering".
It reads the data through :mod:`gdbn.models.motion.scan` (shard by shard,
compact per-leg summaries, then only the words it keeps), so its memory does
not grow with the number of missions (``docs/design.md``, "Scale").
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
import torch

from gdbn._checks import check_scalar
from gdbn.models.motion.candidates import _check_scales
from gdbn.models.motion.geometry import _F64
from gdbn.models.motion.legs import _FEATURE_SCALE, _leg_velocities, _Word
from gdbn.models.motion.letters import MotionLetters
from gdbn.models.motion.scan import LegSummary, ShardMap, fetch_words, scan_legs, word_grid

__all__ = ["FittingMixin"]


class FittingMixin:
    """Fitting of :class:`~gdbn.models.motion.MotionDictionary` from a demonstration dataset."""

    def _validate_params(self) -> None:
        check_scalar(self.max_letters, "max_letters", numbers.Integral, low=2)
        check_scalar(self.offset_bin, "offset_bin", numbers.Real, low=0.0, include_low=False)
        check_scalar(self.words_per_bin, "words_per_bin", numbers.Integral, low=1)
        check_scalar(self.window, "window", numbers.Real, low=1.5)
        check_scalar(
            self.grid_step, "grid_step", numbers.Real, low=0.0, high=0.25, include_low=False
        )
        check_scalar(
            self.alpha,
            "alpha",
            numbers.Real,
            low=0.0,
            high=1.0,
            include_low=False,
            include_high=False,
        )
        check_scalar(self.max_training_letters, "max_training_letters", numbers.Integral, low=100)
        check_scalar(self.reg_covar, "reg_covar", numbers.Real, low=0.0)
        check_scalar(self.random_state, "random_state", numbers.Integral, low=0)
        _check_scales(self.scales)

    def fit_dataset(
        self, dataset: Any, mission_ids: Any = None, *, shard_map: ShardMap | None = None
    ) -> FittingMixin:
        """Learn letters, words and tokens from a dataset's H1 (evasive) flights.

        Parameters
        ----------
        dataset : gdbn.datasets.storage.Dataset
        mission_ids : iterable of int, optional
            Train on these missions only.
        shard_map : callable, optional
            ``shard_map(fn, tasks) -> list`` running the per-shard passes
            (:mod:`gdbn.models.motion.scan`) in task order; default in this
            process. The fit is the same for any shard map.

        Returns
        -------
        MotionDictionary
            ``self``, fitted.

        Notes
        -----
        Only H1 rows are read, one shard at a time (docs/design.md, "Scale"):
        the H0 legs are all straight, and the straight H1 legs are the same
        nominal word. Words come from single-jammer evasive legs; a
        multi-jammer leg counts for its token but is not a word (its profile
        around one jammer is shaped by another). A first pass keeps compact
        per-leg summaries; the words the fit uses are rebuilt by a second.
        """
        self._validate_params()
        scan = scan_legs(dataset, mission_ids, self.window, self.grid_step, shard_map)
        speed, step_m = scan.speed_mps, scan.step_m
        grid = word_grid(self.window, self.grid_step)
        n_words = len(scan.word_key)
        if not n_words:
            raise ValueError(
                "dataset: no single-jammer evasive leg in the H1 flights of the selected "
                f"missions (evasive legs: {len(scan.leg_type)}); Dictionary 2 needs at least one"
            )
        keys = sorted(set(scan.leg_type))
        tokens = [(0.0, 0.0)] + keys
        counts = np.zeros(len(tokens))
        counts[0] = len(scan.nominal_lengths)
        for key in scan.leg_type:
            counts[1 + keys.index(key)] += 1

        rng = np.random.default_rng(self.random_state)
        picked = _letter_words(
            rng.permutation(n_words), scan.word_points - 1, int(self.max_training_letters)
        )
        chosen = self._choose_words(scan, tokens)
        words = fetch_words(scan, picked + [i for _, i, _ in chosen], shard_map)
        self._fit_letters(scan.nominal_lengths, [words[i] for i in picked], speed, step_m, rng)
        self._fit_words(chosen, words, tokens, grid, speed)
        self.tokens_ = torch.as_tensor(np.array(tokens), dtype=_F64)
        self.token_counts_ = torch.as_tensor(counts, dtype=_F64)
        self.token_probs_ = self.token_counts_ / self.token_counts_.sum()
        self.grid_ = torch.as_tensor(grid, dtype=_F64)
        self.speed_mps_ = float(speed)
        self.step_m_ = float(step_m)
        self.step_duration_s_ = float(step_m / speed)
        self.n_legs_ = {
            "evasive": len(scan.leg_type),
            "single_jammer": len(scan.leg_type) - scan.n_multi,
            "multi_jammer": scan.n_multi,
            "non_monotone": scan.n_nonmono,
            "nominal": len(scan.nominal_lengths),
            "words_from": n_words,
        }
        self._bind_levels()
        return self

    def _fit_letters(
        self,
        nominal_lengths: np.ndarray,
        words: list[_Word],
        speed: float,
        step_m: float,
        rng: np.random.Generator,
    ) -> None:
        # The problem is symmetric about the leg and words are executed in
        # both orientations, so the vocabulary learns every word mirrored too.
        # ``words`` are the ones :func:`_letter_words` picked, in its order.
        seqs: list[np.ndarray] = []
        fulls: list[np.ndarray] = []
        for word in words:
            v, full = _leg_velocities(word.letters_xy, speed)
            mirrored = v * np.array([1.0, -1.0])
            seqs += [v, mirrored]
            fulls += [full, full]
        # A few nominal words, so that straight flight is a letter of its own
        # without dominating the vocabulary (every nominal letter is equal).
        n_nom = min(len(nominal_lengths), max(1, len(seqs) // 20))
        for length in nominal_lengths[rng.permutation(len(nominal_lengths))[:n_nom]]:
            length = int(min(max(length, 2), 200))
            seqs.append(np.tile([speed, 0.0], (length, 1)))
            fulls.append(np.ones(length, dtype=bool))
        letters = MotionLetters(
            max_letters=int(self.max_letters),
            reg_covar=max(float(self.reg_covar), 1e-6),
            random_state=int(self.random_state),
        ).fit(seqs)
        vocab = letters.vocabulary_
        means = letters.letter_means_
        self.letters_ = letters
        self.letter_velocities_ = torch.cat([means, torch.zeros(len(means), 1, dtype=_F64)], dim=-1)
        self.nominal_letter_ = int(vocab.predict(np.array([[speed, 0.0]]))[0])
        # Sigma of eq. (14): the flown step around the letter's step, over
        # full steps (the last, shorter step of a leg is a resampling artefact).
        dt = step_m / speed  # a full step is v * dt
        resid = []
        for v, full in zip(seqs, fulls, strict=True):
            lab = vocab.predict(v)
            r = (v - means.numpy()[lab]) * dt
            resid.append(r[full])
        R = np.concatenate(resid) if resid else np.zeros((0, 2))
        cov = R.T @ R / max(len(R), 1)
        self.process_cov_ = torch.as_tensor(
            0.5 * (cov + cov.T) + max(float(self.reg_covar), 1e-8) * np.eye(2), dtype=_F64
        )

    def _choose_words(
        self, scan: LegSummary, tokens: list[tuple[float, float]]
    ) -> list[tuple[int, int, float]]:
        """Choose the representative words of every token: (token, word id, weight)."""
        chosen: list[tuple[int, int, float]] = []  # (token, word id, weight)
        by_token: dict[int, list[int]] = {}
        for i, key in enumerate(scan.word_key):
            by_token.setdefault(tokens.index(key), []).append(i)
        for t in range(1, len(tokens)):
            ids = by_token.get(t)
            if not ids:
                # A type met only on multi-jammer legs: borrow the nearest token's words.
                ids = by_token[min(by_token, key=lambda s: _token_distance(tokens[s], tokens[t]))]
            feats = scan.word_features[ids]
            q = np.clip(feats[:, 0], -1.2, 1.2)
            bins = np.floor((q + 1.2) / float(self.offset_bin)).astype(np.int64)
            for b in np.unique(bins):
                members = np.array(ids)[bins == b]
                f = feats[bins == b] / _FEATURE_SCALE
                reps = _farthest_points(f, int(self.words_per_bin))
                d = ((f[:, None, :] - f[reps][None, :, :]) ** 2).sum(-1)
                owner = d.argmin(1)
                weight = np.bincount(owner, minlength=len(reps)).astype(np.float64)
                order = np.argsort(feats[bins == b][reps, 0], kind="stable")
                for k in order:
                    chosen.append((t, int(members[reps[k]]), float(weight[k])))
        return chosen

    def _fit_words(
        self,
        chosen: list[tuple[int, int, float]],
        words: dict[int, _Word],
        tokens: list[tuple[float, float]],
        grid: np.ndarray,
        speed: float,
    ) -> None:
        vocab = self.letters_.vocabulary_
        G = len(grid)
        W = 1 + len(chosen)
        letter_seqs = [np.zeros(0, dtype=np.int64)]
        heights = np.full((W, G), np.nan)
        offsets = np.full(W, np.nan)
        features = np.full((W, 3), np.nan)
        weights = np.zeros(W)
        start = np.zeros((W, 2))
        token_of = np.zeros(W, dtype=np.int64)
        weights[0] = 1.0
        for k, (t, i, wgt) in enumerate(chosen, start=1):
            w = words[i]
            v, _ = _leg_velocities(w.letters_xy, speed)
            letter_seqs.append(vocab.predict(v) if len(v) else np.zeros(0, dtype=np.int64))
            heights[k] = w.heights
            offsets[k] = w.offset
            features[k] = w.features
            weights[k] = wgt
            start[k] = w.start
            token_of[k] = t
        L = max(1, max(len(s) for s in letter_seqs))
        letters = np.full((W, L), -1, dtype=np.int64)
        for k, s in enumerate(letter_seqs):
            letters[k, : len(s)] = s
        n_tokens = len(tokens)
        offsets_tok = np.searchsorted(token_of, np.arange(n_tokens + 1), side="left")
        offsets_tok[-1] = W
        per = np.diff(offsets_tok)
        probs = np.zeros((n_tokens, int(per.max())))
        for t in range(n_tokens):
            wts = weights[offsets_tok[t] : offsets_tok[t + 1]]
            probs[t, : len(wts)] = wts / wts.sum()
        self.word_token_ = torch.as_tensor(token_of)
        self.token_word_offsets_ = torch.as_tensor(offsets_tok.astype(np.int64))
        self.word_offset_ = torch.as_tensor(offsets, dtype=_F64)
        self.word_features_ = torch.as_tensor(features, dtype=_F64)
        self.word_heights_ = torch.as_tensor(heights, dtype=_F64)
        self.word_weights_ = torch.as_tensor(weights, dtype=_F64)
        self.word_probs_ = torch.as_tensor(probs, dtype=_F64)
        self.word_letters_ = torch.as_tensor(letters)
        self.word_lengths_ = torch.as_tensor(np.array([len(s) for s in letter_seqs]))
        self.word_start_ = torch.as_tensor(start, dtype=_F64)


def _letter_words(order: np.ndarray, n_letters: np.ndarray, budget: int) -> list[int]:
    """Words the velocity letters train on: in ``order``, while the letter budget lasts.

    A word of ``n`` letters takes ``2 n`` of the budget (it is learnt mirrored
    too); words of fewer than two letters are skipped; the first word is
    always taken.
    """
    picked: list[int] = []
    for i in order:
        n = int(n_letters[i])
        if n < 2:
            continue
        if 2 * n > budget and picked:
            break
        picked.append(int(i))
        budget -= 2 * n
    return picked


def _token_distance(a: tuple[float, float], b: tuple[float, float]) -> float:
    ra, pa = a
    rb, pb = b
    dr = (ra - rb) / max(ra, rb, 1e-9)
    dp = math.log(max(pa, 1e-12) / max(pb, 1e-12))
    return dr * dr + dp * dp


def _farthest_points(f: np.ndarray, k: int) -> np.ndarray:
    """Deterministic farthest-point sample of ``k`` rows, starting at the medoid-ish row."""
    n = len(f)
    if n <= k:
        return np.arange(n)
    centre = np.median(f, axis=0)
    chosen = [int(np.argmin(((f - centre) ** 2).sum(-1)))]
    d = ((f - f[chosen[0]]) ** 2).sum(-1)
    while len(chosen) < k:
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, ((f - f[nxt]) ** 2).sum(-1))
    return np.array(chosen)
