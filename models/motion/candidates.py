"""Candidate paths: a token's words transferred to a new leg and jammer position.

This module owns :class:`CandidatePaths` and the word-transfer geometry of
Dictionary 2 (:class:`CandidatesMixin`, mixed into
:class:`~gdbn.models.motion.MotionDictionary`): a word's profile is placed at
a jammer hypothesis, in both mirror orientations and at several scales, and
joined to the leg's ends by tangents (the upper envelope described in
:mod:`gdbn.models.motion`); :meth:`CandidatesMixin.plan_leg` plans a leg
around several known jammers. See ``docs/design.md``, "Decisions on the
paper's loose ends".
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch

from gdbn._checks import check_is_fitted, check_scalar
from gdbn.models.motion.geometry import (
    _F64,
    _envelope,
    _leg_frame,
    _numpy,
    _point,
    _resample,
    _upper_hull,
)
from gdbn.models.motion.legs import _FEATURE_SCALE, _approach
from gdbn.models.motion.risk import path_risk

__all__ = ["CandidatePaths", "CandidatesMixin"]

_FITTED = ("tokens_", "token_probs_", "word_heights_", "word_probs_", "letters_")


class CandidatePaths(NamedTuple):
    """World-frame candidate paths of one leg built from a token's words.

    Attributes
    ----------
    paths : Tensor of float64 of shape (n, P, 2)
        Polylines, each resampled to ``P`` points equally spaced along it
        (spacing at most ``spacing_m``); they start at the start point (the
        leg's start or ``from_xy``) and end at the leg's end.
    lengths_m : Tensor of shape (n,)
        Their lengths.
    word : LongTensor of shape (n,)
        Global word index (``0`` is the nominal straight word of ``T_0``).
    side : Tensor of shape (n,)
        ``+1`` when the path passes the jammer on its left (the jammer on
        the path's right, looking along the leg), ``-1`` when mirrored.
    scale : Tensor of shape (n,)
        Profile scaling (the disk the word clears has radius ``scale * r``).
    hypothesis : LongTensor of shape (n,)
        Index of the jammer position the candidate was built for.
    clearance_m : Tensor of shape (n,)
        Smallest horizontal distance from that jammer position, over the
        points after the path has left its disk (a path starting inside the
        disk is judged from the first point outside it).
    """

    paths: torch.Tensor
    lengths_m: torch.Tensor
    word: torch.Tensor
    side: torch.Tensor
    scale: torch.Tensor
    hypothesis: torch.Tensor
    clearance_m: torch.Tensor


class CandidatesMixin:
    """Word transfer of :class:`~gdbn.models.motion.MotionDictionary` (its fitted words).

    Reads the dictionary's ``tokens_``, ``grid_``, ``word_heights_``,
    ``word_features_``, ``word_token_``, ``token_word_offsets_`` and
    ``scales``; ``_check_token`` and ``nearest_token`` come from the
    dictionary.
    """

    def word_path(self, word: int, radius_m: float | None = None) -> torch.Tensor:
        """Return a word's profile as a polyline in the jammer frame, in metres.

        Parameters
        ----------
        word : int
            Global word index (not the nominal word 0).
        radius_m : float, optional
            Radius to scale by (the token's by default).

        Returns
        -------
        Tensor of shape (G, 2)
            ``(xi * r, w(xi) * r)``: the jammer at the origin, the leg along
            ``+x``, the path passing the jammer on its left.
        """
        check_is_fitted(self, _FITTED)
        if not 1 <= int(word) < self.n_words:
            raise ValueError(f"word must lie in [1, {self.n_words}) (0 is straight); got {word}")
        r = float(self.tokens_[self.word_token_[word], 0]) if radius_m is None else radius_m
        return torch.stack([self.grid_, self.word_heights_[word]], -1) * r

    def candidate_paths(
        self,
        token: int,
        leg_start_xy: Any,
        leg_end_xy: Any,
        jammer_xy: Any,
        from_xy: Any = None,
        *,
        n_max: int = 48,
        scales: Sequence[float] | None = None,
        radius_m: float | None = None,
        spacing_m: float = 2.0,
        include_nominal: bool = False,
    ) -> CandidatePaths:
        """Transform the token's words to this leg and jammer position, in both mirrors.

        For every jammer hypothesis, mirror orientation and scale, the words
        whose index features ``(q, 1/|xi_a|, 1/|xi_b|)`` are nearest to the
        leg's are placed at the jammer and joined to the start and end point
        by tangents (module docstring). All candidates are built in one
        batched pass.

        Parameters
        ----------
        token : int
            Token index (e.g. :meth:`nearest_token`); ``0`` gives the straight path.
        leg_start_xy, leg_end_xy : array-like of shape (2,)
            The leg's regions (they define the leg frame).
        jammer_xy : array-like of shape (2,) or (k, 2)
            Jammer position hypotheses (e.g. the posterior's modes).
        from_xy : array-like of shape (2,), optional
            The UAV's current position mid-leg: paths start there.
        n_max : int
            Largest number of candidates: ``max(1, n_max // (k * 2 *
            len(scales)))`` words per hypothesis, mirror and scale, in
            hypothesis order (so pass a few modes of a posterior, not its
            particles: candidates past ``n_max`` are dropped).
        scales : sequence of float, optional
            Profile scalings (>= 1; ``self.scales`` by default).
        radius_m : float, optional
            Jamming radius (the token's by default).
        spacing_m : float
            Largest spacing of the resampled points.
        include_nominal : bool
            Also return the straight path (word 0) first.

        Returns
        -------
        CandidatePaths

        References
        ----------
        Krayani et al., Section III-C: the token ``T_theta*`` and its words
        (eq. 21 chooses among them).
        """
        t = self._check_token(token)
        scales = np.array(_check_scales(self.scales if scales is None else scales))
        check_scalar(n_max, "n_max", numbers.Integral, low=1)
        check_scalar(spacing_m, "spacing_m", numbers.Real, low=0.0, include_low=False)
        A = _point(leg_start_xy, "leg_start_xy")
        B = _point(leg_end_xy, "leg_end_xy")
        S = A if from_xy is None else _point(from_xy, "from_xy")
        J = _jammer_points(jammer_xy)
        r = float(self.tokens_[t, 0]) if radius_m is None else float(radius_m)
        if t == 0 or r <= 0:
            one = np.zeros(1)
            return _pack(np.stack([S, B])[None], one, one + 1, one + 1, one, J, r, spacing_m)
        m = max(1, n_max - (1 if include_nominal else 0))
        hyp, side, scale, word = self._nearest_words(t, A, B, S, J, r, scales, n_max)
        hyp, side, scale, word = hyp[:m], side[:m], scale[:m], word[:m]
        world = self._placed_words(A, B, S, J, r, hyp, side, scale, word)
        if include_nominal:
            straight = np.concatenate([S[None], np.broadcast_to(B, (world.shape[1] - 1, 2))])
            world = np.concatenate([straight[None], world])
            word = np.concatenate([[0], word])
            side = np.concatenate([[1.0], side])
            scale = np.concatenate([[1.0], scale])
            hyp = np.concatenate([[0], hyp])
        return _pack(world, word, side, scale, hyp, J, r, spacing_m)

    def _nearest_words(
        self, t: int, A, B, S, J, r: float, scales: np.ndarray, n_max: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Token ``t``'s words nearest the leg's index features, per hypothesis, mirror, scale.

        Returns
        -------
        hyp, side, scale, word : ndarray of shape (k * 2 * len(scales) * per,)
            In hypothesis, mirror, scale, rank order.
        """
        u, nv, L = _leg_frame(A, B)
        dx, dy = (J - A) @ u, (J - A) @ nv  # (k,)
        xs = float((S - A) @ u)
        lo, hi = self.token_word_offsets_[t : t + 2].tolist()
        feats = self.word_features_.numpy()[lo:hi] / _FEATURE_SCALE
        k = J.shape[0]
        sides = np.array([1.0, -1.0])
        f = np.stack(
            np.broadcast_arrays(
                sides[None, :] * dy[:, None] / r,
                _approach((xs - dx) / r)[:, None],
                _approach((L - dx) / r)[:, None],
            ),
            -1,
        )
        f = f / _FEATURE_SCALE  # (k, 2, 3)
        d = ((feats[None, None] - f[:, :, None]) ** 2).sum(-1)  # (k, 2, n_words)
        per = max(1, min(hi - lo, n_max // (k * 2 * len(scales))))
        near = lo + np.argsort(d, axis=-1, kind="stable")[..., :per]  # (k, 2, per)
        shape = (k, 2, len(scales), per)
        hyp = np.broadcast_to(np.arange(k)[:, None, None, None], shape).reshape(-1)
        side = np.broadcast_to(sides[None, :, None, None], shape).reshape(-1)
        scale = np.broadcast_to(scales[None, None, :, None], shape).reshape(-1)
        word = np.broadcast_to(near[:, :, None, :], shape).reshape(-1)
        return hyp, side, scale, word

    def _placed_words(self, A, B, S, J, r: float, hyp, side, scale, word) -> np.ndarray:
        """Words' profiles placed at their jammer and joined to the leg's ends, world frame.

        Returns
        -------
        ndarray of shape (n, G + 2, 2)
        """
        u, nv, L = _leg_frame(A, B)
        dx, dy = (J - A) @ u, (J - A) @ nv
        xs, ys = float((S - A) @ u), float((S - A) @ nv)
        R = r * scale
        dxh, dyc = dx[hyp], side * dy[hyp]
        verts = _envelope(
            self.grid_.numpy(),
            self.word_heights_.numpy()[word],
            (xs - dxh) / R,
            (side * ys - dyc) / R,
            (L - dxh) / R,
            -dyc / R,
        )  # (n, G + 2, 2) jammer frame
        x = dxh[:, None] + R[:, None] * verts[..., 0]
        y = side[:, None] * (dyc[:, None] + R[:, None] * verts[..., 1])
        return A + x[..., None] * u + y[..., None] * nv

    def plan_leg(
        self,
        leg_start_xy: Any,
        leg_end_xy: Any,
        jammer_xy: Any,
        radius_m: Any,
        power_w: Any,
        *,
        n_max: int = 48,
        scales: Sequence[float] | None = None,
        spacing_m: float = 2.0,
    ) -> torch.Tensor:
        """Plan a leg around known jammers with the dictionary's words.

        The leg is split at the midpoints between consecutive jammers'
        projections on it; each piece takes the candidates of its jammer's
        token (:meth:`candidate_paths`) and keeps the one of least exposure
        to all the given disks (:func:`path_risk`, the known-jammer case of
        eq. 21), then the shortest.

        Parameters
        ----------
        leg_start_xy, leg_end_xy : array-like of shape (2,)
        jammer_xy : array-like of shape (k, 2)
        radius_m, power_w : array-like of shape (k,)
            The jammers' types (each picks its token with :meth:`nearest_token`).
        n_max, scales, spacing_m
            As in :meth:`candidate_paths`.

        Returns
        -------
        Tensor of shape (P, 2)
            The planned polyline from the start to the end.
        """
        check_is_fitted(self, _FITTED)
        A = _point(leg_start_xy, "leg_start_xy")
        B = _point(leg_end_xy, "leg_end_xy")
        J = _numpy(jammer_xy).reshape(-1, 2)
        radii = _numpy(radius_m).reshape(-1)
        powers = _numpy(power_w).reshape(-1)
        if not (len(radii) == len(powers) == J.shape[0]):
            raise ValueError(
                f"jammer_xy, radius_m and power_w must describe the same k jammers; got "
                f"{J.shape[0]}, {len(radii)} and {len(powers)}"
            )
        if J.shape[0] == 0:
            return torch.from_numpy(np.stack([A, B]))
        pieces = self._split_leg_paths(A, B, J, radii, powers, n_max, scales, spacing_m)
        paths = [np.concatenate([pieces[0]] + [p[1:] for p in pieces[1:]])]
        if J.shape[0] > 1:
            # Jammers passed on one side: one envelope over all their profiles
            # (the expert's bitangent between two disks), for either side.
            for side in (1.0, -1.0):
                for scale in _check_scales(self.scales if scales is None else scales):
                    paths.append(self._joint_path(A, B, J, radii, powers, side, scale))
        best = _least_exposed_path(paths, J, radii, spacing_m)
        return torch.from_numpy(np.ascontiguousarray(best))

    def _split_leg_paths(self, A, B, J, radii, powers, n_max, scales, spacing_m) -> list:
        """Least exposed candidate of each piece of the leg split between its jammers."""
        u, _, L = _leg_frame(A, B)
        along = (J - A) @ u
        order = np.argsort(along, kind="stable")
        mids = 0.5 * (along[order[1:]] + along[order[:-1]])
        cuts = np.clip(np.concatenate([[0.0], mids, [L]]), 0.0, L)
        pieces = []
        for i, j in enumerate(order.tolist()):
            # Each piece is a sub-leg from one cut to the next with one jammer.
            cand = self.candidate_paths(
                self.nearest_token(float(radii[j]), float(powers[j])),
                A + cuts[i] * u,
                A + cuts[i + 1] * u,
                J[j],
                n_max=n_max,
                scales=scales,
                radius_m=float(radii[j]),
                spacing_m=spacing_m,
                include_nominal=True,
            )
            pieces.append(cand.paths[_least_exposed(cand, J, radii)].numpy())
        return pieces

    def _joint_path(self, A, B, J, radii, powers, side, scale) -> np.ndarray:
        """Upper hull of several jammers' word profiles, all passed on one side."""
        u, nv, L = _leg_frame(A, B)
        dx, dy = (J - A) @ u, (J - A) @ nv
        pts = []
        for k in range(J.shape[0]):
            t = self.nearest_token(float(radii[k]), float(powers[k]))
            lo, hi = self.token_word_offsets_[t : t + 2].tolist()
            r = float(radii[k])
            f = np.array([side * dy[k] / r, _approach(-dx[k] / r), _approach((L - dx[k]) / r)])
            feats = self.word_features_.numpy()[lo:hi]
            w = lo + int(np.argmin((((feats - f) / _FEATURE_SCALE) ** 2).sum(-1)))
            R = r * scale
            pts.append(
                np.stack(
                    [
                        dx[k] + R * self.grid_.numpy(),
                        side * dy[k] + R * self.word_heights_.numpy()[w],
                    ],
                    -1,
                )
            )
        prof = np.concatenate(pts)
        prof = prof[(prof[:, 0] > 0.0) & (prof[:, 0] < L)]
        prof = prof[np.argsort(prof[:, 0], kind="stable")]
        hull = _upper_hull(np.zeros(2), prof, np.array([L, 0.0]), len(prof) + 2)
        return A + hull[:, :1] * u + side * hull[:, 1:] * nv


def _jammer_points(jammer_xy: Any) -> np.ndarray:
    J = _numpy(jammer_xy).reshape(-1, 2)
    if J.shape[0] == 0 or not np.isfinite(J).all():
        raise ValueError(f"jammer_xy must hold finite (k, 2) positions; got {jammer_xy!r}")
    return J


def _check_scales(scales: Any) -> tuple[float, ...]:
    try:
        out = tuple(float(s) for s in scales)
    except TypeError:
        raise ValueError(f"scales must be a sequence of floats >= 1; got {scales!r}") from None
    if not out or any(not (math.isfinite(s) and s >= 1.0) for s in out):
        raise ValueError(
            f"scales must be a non-empty sequence of finite floats >= 1; got {scales!r}"
        )
    return out


def _pack(verts, word, side, scale, hyp, J, r, spacing_m) -> CandidatePaths:
    seg = np.hypot(*np.diff(verts, axis=1).transpose(2, 0, 1))
    P = max(2, int(math.ceil(float(seg.sum(-1).max()) / spacing_m)) + 1)
    paths, _ = _resample(verts, P)
    lengths = np.hypot(*np.diff(paths, axis=1).transpose(2, 0, 1)).sum(-1)
    hyp = np.asarray(hyp, dtype=np.int64)
    d = np.hypot(*(paths - J[hyp][:, None, :]).transpose(2, 0, 1))  # (n, P)
    if r > 0:
        # Judge a path that starts inside the disk from its first point outside.
        outside = d > r
        first = np.where(outside.any(-1), outside.argmax(-1), P - 1)
        clearance = np.where(np.arange(P)[None, :] >= first[:, None], d, np.inf).min(-1)
    else:
        clearance = d.min(-1)
    # Copies: some inputs are read-only broadcast views.
    return CandidatePaths(
        torch.tensor(paths, dtype=_F64),
        torch.tensor(lengths, dtype=_F64),
        torch.tensor(np.asarray(word), dtype=torch.long),
        torch.tensor(np.asarray(side), dtype=_F64),
        torch.tensor(np.asarray(scale), dtype=_F64),
        torch.tensor(hyp, dtype=torch.long),
        torch.tensor(clearance, dtype=_F64),
    )


def _least_exposed(cand: CandidatePaths, J: np.ndarray, radii: np.ndarray) -> int:
    risk = path_risk(cand.paths, J, None, radii, resolution_m=0.0)
    # Lexicographic: exposure to the known disks first, then length.
    key = risk.exposure_m.numpy() * 1e6 + cand.lengths_m.numpy()
    return int(np.argmin(key))


def _least_exposed_path(paths: list, J: np.ndarray, radii: np.ndarray, spacing_m: float):
    """Pick the polyline of least exposure to the known disks, then the shortest."""
    if len(paths) == 1:
        return paths[0]
    P = max(len(p) for p in paths)
    padded = np.stack([np.concatenate([p, np.broadcast_to(p[-1], (P - len(p), 2))]) for p in paths])
    seg = np.hypot(*np.diff(padded, axis=1).transpose(2, 0, 1))
    P = max(2, int(math.ceil(float(seg.sum(-1).max()) / spacing_m)) + 1)
    resampled, lengths = _resample(padded, P)
    risk = path_risk(resampled, J, None, radii, resolution_m=0.0)
    best = int(np.argmin(risk.exposure_m.numpy() * 1e6 + lengths))
    return paths[best]
