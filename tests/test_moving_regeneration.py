"""Joint position-velocity regeneration of moving jammer trackers (issue 13, item 3).

Seeded; each statistical assertion states its tolerance.
"""

import math

import numpy as np
import torch

from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.point_channel import PointChannel
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.localisation import JammerLocaliser
from gdbn.inference.localisation.motion_constraint import (
    _counts,
    _draw,
    _mixture_log_density,
    moving_contacts,
    refine_to_contacts,
    sample_moving_centres,
)

DT = torch.float64
R = 50.0


def _contacts_of(q, v, lags, gap=1.0, seed=0):
    """Contacts whose annuli hold a jammer at ``q + v lag``: b at distance r - gap/2."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * math.pi, len(lags))
    c = q[None] + v[None] * np.asarray(lags)[:, None]
    b = c + (R - 0.5 * gap) * np.stack([np.cos(ang), np.sin(ang)], -1)
    return torch.tensor(b), torch.tensor(lags, dtype=DT), torch.full((len(lags),), gap, dtype=DT)


def test_pair_draws_hold_both_contacts_in_the_moving_frame():
    b, lag, gap = _contacts_of(np.array([500.0, 500.0]), np.array([1.5, -0.5]), [-20.0, 0.0])
    g = torch.Generator().manual_seed(0)
    r = torch.full((4000,), R, dtype=DT)
    xy, vel, log_q = sample_moving_centres(b, lag, gap, r, (0.5, 3.0), g)
    ok = torch.isfinite(log_q)
    c = xy[:, None, :] + vel[:, None, :] * lag[None, :, None]
    rho = torch.linalg.vector_norm(c - b[None], dim=-1)
    inside = (rho <= R + 1e-9) & (rho >= R - 1.0 - 1e-9)  # (n, 2)
    n_single = _counts(4000, 1)[0]  # rows [0, n_single) single annuli (round robin)
    single, pair = torch.arange(4000) < n_single, torch.arange(4000) >= n_single
    own = inside[torch.arange(4000), torch.arange(4000) % 2]
    # each valid draw lies in the annulus it was drawn from, a pair draw in both
    # (rounding only); a pair draw is void only where the shifted circles miss
    assert bool(own[single & ok].all())
    assert bool(inside[pair & ok].all())
    assert int((pair & ok).sum()) > 500


def test_mixture_density_integrates_to_its_support_area():
    # E_q[1 / q(x)] is the area of q's support: the union of the contacts'
    # annuli in the moving frame (fixed velocity, so the check is 2-D)
    b, lag, gap = _contacts_of(np.array([500.0, 500.0]), np.array([2.0, 1.0]),
                               [-30.0, -12.0, 0.0], gap=2.0)
    n = 200_000
    vel = torch.tensor([[2.0, 1.0]], dtype=DT).expand(n, 2)
    r = torch.full((n,), R, dtype=DT)
    g = torch.Generator().manual_seed(1)
    xy = _draw(b, lag, gap, r, vel, g)
    ok = torch.isfinite(xy).all(-1)
    log_q = _mixture_log_density(torch.where(ok[:, None], xy, 0.0), vel, b, lag, gap, r)
    inv = torch.where(ok, torch.exp(-log_q), 0.0)
    est = float(inv.mean())
    # quadrature of the union on a 0.05 m grid
    c0 = b - torch.tensor([2.0, 1.0], dtype=DT)[None] * lag[:, None]  # annulus centres at ref
    lo, hi = c0.min(0).values - R - 1, c0.max(0).values + R + 1
    gx = torch.arange(float(lo[0]), float(hi[0]), 0.05, dtype=DT)
    gy = torch.arange(float(lo[1]), float(hi[1]), 0.05, dtype=DT)
    area = 0.0
    for y in gy.split(400):
        pts = torch.stack(torch.meshgrid(gx, y, indexing="ij"), -1).reshape(-1, 2)
        rho = torch.cdist(pts, c0)
        area += float(((rho <= R) & (rho >= R - 2.0)).any(-1).sum()) * 0.05**2
    # Monte Carlo error of 2e5 draws of a heavy-ish 1/q: within 3%
    assert abs(est / area - 1.0) < 0.03


def test_refinement_pulls_draws_into_four_contacts_annuli():
    q, v = np.array([400.0, 600.0]), np.array([-1.2, 2.1])
    b, lag, gap = _contacts_of(q, v, [-60.0, -35.0, -20.0, 0.0])
    g = torch.Generator().manual_seed(2)
    n = 500
    start = torch.tensor(q)[None] + 2.0 * torch.randn((n, 2), generator=g, dtype=DT)
    vs = torch.tensor(v)[None] + 0.1 * torch.randn((n, 2), generator=g, dtype=DT)

    def in_all(xy, vel):
        c = xy[:, None, :] + vel[:, None, :] * lag[None, :, None]
        rho = torch.linalg.vector_norm(c - b[None], dim=-1)
        return float(((rho <= R) & (rho >= R - 1.0)).all(-1).to(DT).mean())

    xy, vel = refine_to_contacts(start, vs, b, lag, gap, torch.full((n,), R, dtype=DT))
    # from starts ~2 m / 0.1 m/s off (a few % inside all four annuli) at
    # least 90% of the draws end inside every one of them
    assert in_all(start, vs) < 0.1
    assert in_all(xy, vel) > 0.9


def test_moving_contacts_pick_boundary_steps_in_time_order():
    idx = np.arange(10)
    step = np.array([0, 1, 2, 3, 4, 10, 11, 12, 13, 14])  # a gap between 4 and 10
    idx = np.array([0, 1, 2, 3, 4, 20, 21, 22, 23, 24])
    xy = np.stack([np.arange(10.0), np.zeros(10)], -1)
    jammed = np.array([0, 0, 1, 1, 0, 0, 1, 0, 0, 0], bool)
    cxy, cstep, gap = moving_contacts(idx, step, xy, jammed, jammed, 2.0)
    # entries at steps 2 and 11, exits at 3 and 11; none across the index gap
    assert cstep.tolist() == [2.0, 3.0, 11.0, 11.0]
    assert np.allclose(gap, 1.0)
    assert cxy[0].tolist() == [2.0, 0.0]


# ------------------------------------------------------------- localiser

TRUTH = np.array([500.0, 500.0])
VELOCITY = [1.2, 0.6]
# three crossings of a jammer driving east-north-east, ~25 s apart
PATH = ((380, 480), (640, 480), (640, 560), (380, 560), (380, 640), (700, 520))


def moving_flight(seed=0, n_particles=500):
    sc = parse_scenario({"schema": 1, "targets": [{"position": [100.0, 100.0]}],
                         "jammers": [{"position": TRUTH.tolist(), "power_w": 0.5,
                                      "radius_m": R, "velocity_mps": VELOCITY}]})
    xy = resample_polyline(np.asarray(PATH, dtype=float), 1.0)
    truth = PointChannel(sc)
    rng = np.random.default_rng(seed)
    z = np.array([truth.at(x, y, i).sinr_db for i, (x, y) in enumerate(xy)])
    z = z + sc.channel.sinr_noise_db * rng.standard_normal(len(xy))
    loc = JammerLocaliser(sc, n_particles, speed_prior_mps=(0.5, 3.0), seed=seed)
    for t in range(len(xy)):
        loc.observe(xy[t], z[t], t)
    return loc, loc.estimates(flush=True), truth.jammer_positions(len(xy) - 1)[0], sc


def test_a_jammer_crossed_three_times_is_one_tracker_at_its_position_now():
    loc, ests, end, sc = moving_flight()
    jammed_runs = np.flatnonzero(np.diff(loc._store.jammed.astype(int)) == 1)
    assert len(jammed_runs) >= 3  # the path does cross the moving disk three times
    assert len(ests) == 1
    est = ests[0]
    # a velocity pinned by three crossings ~25 s apart to a few cm/s: the
    # end position within 5 m (the fixed-velocity prior draw alone misses by
    # tens of metres), the velocity within 0.1 m/s
    assert math.hypot(*(np.asarray(est["position"]) - end)) < 5.0
    assert math.hypot(*(np.asarray(est["velocity_mps"]) - VELOCITY)) < 0.1
    assert loc.n_regenerations_ >= 1


def _tracker(xy, velocity, ref_step, n=4):
    from gdbn.inference.localisation.particles import _Tracker

    tr = _Tracker(
        jammer_xy=torch.tensor([xy] * n, dtype=DT), radius_m=torch.full((n,), R, dtype=DT),
        power_w=torch.full((n,), 0.5, dtype=DT), log_weights=torch.full((n,), -math.log(n)),
        loglik=torch.zeros(n, dtype=DT), hist_idx=np.zeros(0, np.int64), spawn_step=ref_step,
        spawn_index=0, velocity=torch.tensor([velocity] * n, dtype=DT), ref_step=ref_step,
    )
    tr.theta_star = (xy[0], xy[1], R, 0.5)
    tr.theta_star_velocity = tuple(velocity)
    return tr


def test_moving_trackers_merge_on_their_positions_at_the_latest_step():
    sc = parse_scenario({"schema": 1, "targets": [{"position": [100.0, 100.0]}]})
    loc = JammerLocaliser(sc, 4, speed_prior_mps=(0.5, 3.0), seed=0)
    for t in range(301):
        loc._store.append(0.0, 0.0, 0.0, 1.0, t, False)
    # one jammer at 2 m/s east, its theta* held at steps 100 and 300 (20 s
    # apart: 40 m), so at the latest step (300) both say (540, 500)
    loc._trackers = [_tracker((500.0, 500.0), (2.0, 0.0), 100),
                     _tracker((540.0, 500.0), (2.0, 0.0), 300)]
    events = loc._merge()
    assert events == [{"event": "merge", "tracker": 1, "into": 0}]
    # the same two theta* at rest, 40 m apart, stay two jammers
    loc._trackers = [_tracker((500.0, 500.0), (0.0, 0.0), 100),
                     _tracker((540.0, 500.0), (0.0, 0.0), 300)]
    assert loc._merge() == []
