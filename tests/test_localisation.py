"""Jammer localisation: recovery, mirror bimodality, several jammers, Pyro sites, calibration."""

import math

import numpy as np
import pyro
import pyro.poutine as poutine
import pytest
import torch
from pyro.infer.importance import vectorized_importance_weights

from gdbn.datasets.channel import Channel
from gdbn.datasets.expert import resample_polyline
from gdbn.datasets.scenario import parse_scenario
from gdbn.inference.localisation import (
    DiscreteValues,
    JammerLocaliser,
    JammerModel,
    LocalisationError,
    _EntryProposal,
    predicted_sinr_db,
    sbc,
    simulate_sinr,
    systematic_resample,
)

# Jammer centres avoid integer coordinates: with 1 m steps on integer paths an
# integer centre puts path points exactly on the disk boundary (a measure-zero
# event that the posterior handles, but that makes test geometry degenerate).
TRUTH = np.array([500.3, 520.6])


def scenario(jammers=(), **channel):
    return parse_scenario(
        {
            "schema": 1,
            "targets": [{"position": [100.0, 100.0]}],
            "jammers": [dict(j) for j in jammers],
            "channel": channel,
        }
    )


def path(*vertices):
    return resample_polyline(np.asarray(vertices, dtype=float), 1.0)


def fly(loc, xy, z):
    events = []
    for t in range(len(xy)):
        events.extend(loc.observe(xy[t], z[t], t))
    events.extend(loc.flush())
    return events


def weight_near(loc, k, centre, other):
    """Posterior weight of the particles nearer ``centre`` than ``other``."""
    particles, lw = loc.posterior(k)
    xy = particles["jammer_xy"].numpy()
    w = torch.exp(lw).numpy()
    near = np.hypot(*(xy - centre).T) < np.hypot(*(xy - other).T)
    return float(w[near].sum())


# ------------------------------------------------------------------ recovery


def test_recovers_known_jammer_from_two_passes():
    # Two crossing chords (offsets ~20 m) give four boundary crossings: position,
    # radius and power are all identified, with radius and power unknown a priori.
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5, "radius_m": 50.0}])
    xy = path((380, 500), (640, 500), (640, 640), (520, 640), (520, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    loc = JammerLocaliser(
        sc, 1000, radius_prior_m=[40.0, 50.0, 60.0], power_prior_w=[0.2, 0.5, 1.0], seed=0
    )
    events = fly(loc, xy, z)
    assert loc.n_trackers == 1
    assert sum(e["event"] == "spawn" for e in events) == 1
    (est,) = loc.estimates()
    assert math.dist(est["position"], TRUTH) < 5.0  # theta*, eq. (20)
    assert math.dist(est["position_mean"], TRUTH) < 5.0
    assert est["radius_m"] == 50.0 and est["power_w"] == 0.5
    assert est["power_probs"][0.5] > 0.99
    assert est["radius_mean_m"] == pytest.approx(50.0, abs=0.5)
    cov = np.asarray(est["position_cov"])
    assert cov.shape == (2, 2) and np.all(np.linalg.eigvalsh(cov) >= 0)
    assert np.sqrt(np.trace(cov)) < 5.0
    # theta* is a particle whose cumulative abnormality (eq. 19) is within
    # theta_star_delta_nats of the least.
    a_jam = loc.cumulative_abnormality(0)
    particles, _ = loc.posterior(0)
    assert float(a_jam.min()) <= est["abnormality"] <= float(a_jam.min()) + 1.0
    same = np.all(particles["jammer_xy"].numpy() == est["position"], axis=1)
    assert same.any()
    assert float(a_jam[np.flatnonzero(same)[0]]) == pytest.approx(est["abnormality"])


def test_abnormality_is_scaled_squared_error_for_pure_model():
    # D_KL(N(mu, s^2) || N(z, s^2)) = (mu - z)^2 / (2 s^2): A^jam of eq. (19) is the
    # negative log-likelihood minus its constant.
    sc = scenario()
    model = JammerModel(sc)
    xy = torch.tensor(path((400, 500), (600, 500)))
    jam = torch.tensor([[500.0, 520.0], [520.0, 470.0]], dtype=torch.float64)
    r = torch.tensor([50.0, 50.0], dtype=torch.float64)
    p = torch.tensor([0.5, 1.0], dtype=torch.float64)
    signal = model.channel.signal_w(xy)
    base = torch.full((len(xy),), model.noise_w, dtype=torch.float64)
    z = torch.linspace(-10.0, 40.0, len(xy), dtype=torch.float64)
    mu = model.sinr_db(xy, jam[:, None, :], r[:, None], p[:, None], signal, base)
    a_jam = ((mu - z) ** 2).sum(-1) / (2 * model.sinr_noise_db**2)
    ll = model.log_likelihood(jam, r, p, xy, z, signal, base)
    const = len(xy) * (math.log(model.sinr_noise_db) + 0.5 * math.log(2 * math.pi))
    torch.testing.assert_close(-ll - const, a_jam, rtol=1e-10, atol=1e-8)
    # The float32 fast path agrees to ~1e-6 relative.
    ll32 = model.log_likelihood(jam, r, p, xy, z, signal, base, torch.float32)
    torch.testing.assert_close(ll32, ll, rtol=1e-5, atol=1e-2)


# ------------------------------------------------------------------ mirror ambiguity


def test_straight_pass_stays_bimodal():
    # A straight pass 30 m off the centre cannot tell the centre from its mirror
    # image across the path; both modes must keep >= 20% of the weight (seeded;
    # over 40 seeds the truth's share lay in [0.47, 0.53]).
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}])
    mirror = np.array([TRUTH[0], 2 * 490.0 - TRUTH[1]])
    xy = path((350, 490), (650, 490))
    z = simulate_sinr(sc, xy, np.random.default_rng(1))
    loc = JammerLocaliser(sc, 1000, seed=1)
    fly(loc, xy, z)
    assert loc.n_trackers == 1
    share = weight_near(loc, 0, TRUTH, mirror)
    assert 0.2 <= share <= 0.8
    modes = loc.posterior_modes(0)
    assert len(modes) == 2
    ends = sorted(m["position"][1] for m in modes)
    assert ends[0] == pytest.approx(mirror[1], abs=3.0)
    assert ends[1] == pytest.approx(TRUTH[1], abs=3.0)
    # The posterior mean sits between the modes; theta* in one of them.
    est = loc.estimates()[0]
    assert min(math.dist(est["position"], TRUTH), math.dist(est["position"], mirror)) < 3.0


def test_turn_breaks_mirror_ambiguity():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}])
    mirror = np.array([TRUTH[0], 2 * 490.0 - TRUTH[1]])
    xy = path((350, 490), (650, 490), (650, 540), (350, 540))
    z = simulate_sinr(sc, xy, np.random.default_rng(2))
    loc = JammerLocaliser(sc, 1000, seed=2)
    fly(loc, xy, z)
    assert weight_near(loc, 0, TRUTH, mirror) > 0.99
    assert len(loc.posterior_modes(0)) == 1


# ------------------------------------------------------------------ theta* (eq. 20)


def test_theta_star_is_a_central_member_of_the_near_optimal_set():
    # A brief touch: the UAV enters the disk 5.6 m off the line through the
    # centre, turns back after 4 m and leaves where it came in. The data only
    # say that the centre is about r ahead of the entry point: A^jam is flat to
    # within 1 nat over an arc of centres +-90 deg wide, and where on it the
    # least A^jam falls is decided by the noise (for this seed the
    # maximum-likelihood particle is 69 m from the truth). theta* is the
    # medoid of that near-optimal set, so it sits in the middle of the arc.
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5, "radius_m": 50.0}])
    xy = path((350, 515), (465, 515), (350, 515))
    z = simulate_sinr(sc, xy, np.random.default_rng(2))
    loc = JammerLocaliser(sc, 1000, seed=2)
    fly(loc, xy, z)
    assert loc.n_trackers == 1
    (est,) = loc.estimates()
    a_jam = loc.cumulative_abnormality(0).numpy()
    particles, lw = loc.posterior(0)
    pxy = particles["jammer_xy"].numpy()
    allowed = np.isfinite(lw.numpy())
    delta = loc.theta_star_delta_nats
    near = allowed & (a_jam <= a_jam[allowed].min() + delta)
    # (a) theta* is a member of the near-optimal set, with its own radius and power.
    (i,) = np.flatnonzero(near & np.all(pxy == est["position"], axis=1))[:1]
    assert a_jam[i] == pytest.approx(est["abnormality"])
    assert est["abnormality"] <= a_jam[allowed].min() + delta
    assert est["radius_m"] == float(particles["radius_m"][i])
    assert est["power_w"] == float(particles["power_w"][i])
    # (b) the set is a wide arc, and theta* is much closer to the truth than a
    # typical member (seeds 0-5: 0.9-16.3 m against member RMS errors of
    # 31-34 m; 2.5-8.5 m before the arc and constraint moves spread the
    # particles over the whole arc, which moves its medoid by some metres).
    err = np.hypot(*(pxy[near] - TRUTH).T)
    assert near.sum() > 500 and err.max() > 50.0
    star_err = math.dist(est["position"], TRUTH)
    assert star_err < 0.6 * float(np.sqrt(np.mean(err**2)))  # seeds 0-5: ratio <= 0.50
    assert star_err < 0.5 * float(np.median(err))


def test_near_optimal_medoid_stays_inside_the_best_mode():
    # Two mirror modes of near-equal likelihood: theta* is a central member of
    # the mode holding the best-scoring particle (here the smaller one, its
    # best particle at the far edge), not a point between the modes, not the
    # other mode, and not the edge particle itself.
    from gdbn.inference.localisation import _near_optimal_medoid

    gen = torch.Generator().manual_seed(0)
    a = torch.tensor([0.0, 30.0]) + torch.randn(600, 2, generator=gen)
    b = torch.tensor([0.0, -30.0]) + torch.randn(400, 2, generator=gen)
    xy = torch.cat([a, b]).to(torch.float64)
    score = -0.5 * torch.rand(1000, generator=gen, dtype=torch.float64)
    edge = 600 + int(torch.argmin(b[:, 1]))
    score[edge] = 0.0
    score[605] = -math.inf  # excluded by the prior
    score[606] = -1.2  # outside the 1-nat set
    i = _near_optimal_medoid(xy, score, 1.0)
    assert i >= 600 and i != edge
    assert abs(float(xy[i, 1]) + 30.0) < 1.0 and abs(float(xy[i, 0])) < 1.0
    # Without the gap (one connected cloud) every member counts: the medoid is
    # near the centre of the whole set.
    blob = torch.randn(1000, 2, generator=gen, dtype=torch.float64) * 10.0
    j = _near_optimal_medoid(blob, score, 1.0)
    assert float(torch.linalg.vector_norm(blob[j] - blob.median(0).values)) < 3.0
    # delta = 0 (or a set of one or two) is the maximum itself.
    assert _near_optimal_medoid(xy, score, 0.0) == edge
    few = torch.full((1000,), -5.0, dtype=torch.float64)
    few[[3, 700]] = torch.tensor([0.0, -0.5], dtype=torch.float64)
    assert _near_optimal_medoid(xy, few, 1.0) == 3
    # The strided subset of 64 references gives nearly the exact medoid
    # (within 0.2 sd of the cloud, where the summed distance is flat).
    exact = _near_optimal_medoid(blob, score, 1.0, max_refs=2000)
    assert float(torch.linalg.vector_norm(blob[exact] - blob[j])) < 2.0


# ------------------------------------------------------------------ several jammers


def test_two_jammers_at_once():
    truths = np.array([[350.4, 520.3], [650.2, 526.7]])
    powers = [0.2, 1.0]
    sc = scenario([{"position": t.tolist(), "power_w": p} for t, p in zip(truths, powers)])
    xy = path((250, 490), (750, 490), (750, 560), (250, 560))
    z = simulate_sinr(sc, xy, np.random.default_rng(3))
    loc = JammerLocaliser(sc, 1000, seed=3)
    events = fly(loc, xy, z)
    assert loc.n_trackers == 2
    assert [e["step"] for e in events if e["event"] == "spawn"] == sorted(
        e["step"] for e in events if e["event"] == "spawn"
    )
    ests = sorted(loc.estimates(), key=lambda e: e["position"][0])
    for est, truth, power in zip(ests, truths, powers):
        assert math.dist(est["position"], truth) < 5.0
        assert est["power_w"] == power


def test_overlapping_jammers_use_each_others_estimates():
    # Two disks that overlap: inside the lens both jam at once, and each
    # tracker's likelihood must include the other's interference.
    truths = np.array([[470.3, 500.4], [540.6, 510.2]])
    sc = scenario([{"position": t.tolist(), "power_w": 0.5} for t in truths])
    xy = path((380, 480), (640, 480), (640, 540), (380, 540), (380, 500), (640, 500))
    z = simulate_sinr(sc, xy, np.random.default_rng(4))
    loc = JammerLocaliser(sc, 1000, seed=4)
    fly(loc, xy, z)
    assert loc.n_trackers == 2
    ests = sorted(loc.estimates(), key=lambda e: e["position"][0])
    for est, truth in zip(ests, truths):
        assert math.dist(est["position"], truth) < 5.0


def test_far_observations_do_not_touch_trackers():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}])
    xy = path((380, 500), (640, 500), (640, 640), (520, 640), (520, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    loc = JammerLocaliser(sc, 200, seed=0)
    fly(loc, xy, z)
    n_hist = len(loc.history)
    far = path((100, 100), (100, 400))
    zf = simulate_sinr(sc, far, np.random.default_rng(1))
    events = fly(loc, far, zf)
    assert events == [] and len(loc.history) == n_hist


# ------------------------------------------------------------------ robustness, determinism


def test_nan_observations_are_skipped_and_counted():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}])
    xy = path((380, 500), (640, 500), (640, 640), (520, 640), (520, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    bad = [0, 50, 120, 121, 200, 300, 455, 600]
    z[bad[:-2]] = np.nan
    z[bad[-2]] = np.inf
    xy = xy.copy()
    xy[bad[-1]] = [np.nan, 500.0]
    loc = JammerLocaliser(sc, 500, seed=0)
    events = fly(loc, xy, z)
    assert loc.n_skipped_ == len(bad)
    assert loc.n_observed_ == len(xy) - len(bad)
    assert sum(e["event"] == "skip" for e in events) == len(bad)
    (est,) = loc.estimates()
    assert all(math.isfinite(v) for v in est["position"] + est["position_mean"])
    assert math.dist(est["position"], TRUTH) < 5.0
    _, lw = loc.posterior(0)
    assert bool(torch.isfinite(torch.logsumexp(lw, 0)))


def test_same_seed_same_posterior():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 1.0}])
    xy = path((350, 490), (650, 490))
    z = simulate_sinr(sc, xy, np.random.default_rng(5))
    runs = []
    for seed in (11, 11, 12):
        loc = JammerLocaliser(sc, 300, seed=seed)
        fly(loc, xy, z)
        runs.append(loc)
    (pa, la), (pb, lb), (pc, _) = (r.posterior(0) for r in runs)
    assert torch.equal(pa["jammer_xy"], pb["jammer_xy"]) and torch.equal(la, lb)
    assert runs[0].history == runs[1].history
    assert not torch.equal(pa["jammer_xy"], pc["jammer_xy"])


def test_global_rng_untouched():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 1.0}])
    xy = path((350, 490), (650, 490))
    z = simulate_sinr(sc, xy, np.random.default_rng(5))
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    fly(JammerLocaliser(sc, 100, seed=0), xy, z)
    assert torch.equal(torch.rand(3), expected)


def test_true_jammers_are_never_used():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 1.0}])
    loc = JammerLocaliser(sc, 10)
    assert loc.scenario.jammers == [] and loc.channel.n_jammers == 0


def test_physical_model_localises_from_rss_gradient():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}], jamming="physical")
    xy = path((300, 300), (700, 300), (700, 700))
    z = simulate_sinr(sc, xy, np.random.default_rng(6))
    loc = JammerLocaliser(sc, 500, seed=6)
    fly(loc, xy, z)
    assert loc.n_trackers >= 1
    est = loc.estimates()[0]
    assert all(math.isfinite(v) for v in est["position"])
    assert math.dist(est["position_mean"], TRUTH) < 30.0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_particles": 1}, "n_particles"),
        ({"block_size": 0}, "block_size"),
        ({"ess_threshold": 0.0}, "ess_threshold"),
        ({"radius_prior_m": []}, "radius_prior_m"),
        ({"power_prior_w": [-1.0]}, "power_prior_w"),
        ({"position_bounds": ((0, 0), (0, 1))}, "position_bounds"),
        ({"outlier_prob": 1.0}, "outlier_prob"),
        ({"compute_dtype": torch.int64}, "compute_dtype"),
        ({"theta_star_delta_nats": -1.0}, "theta_star_delta_nats"),
        ({"theta_star_delta_nats": math.nan}, "theta_star_delta_nats"),
    ],
)
def test_bad_arguments_name_the_parameter(kwargs, name):
    with pytest.raises(LocalisationError, match=name):
        JammerLocaliser(scenario(), **kwargs)


def test_bad_tracker_index():
    with pytest.raises(LocalisationError, match="k: expected a tracker index"):
        JammerLocaliser(scenario(), 10).posterior(0)


# ------------------------------------------------------------------ Pyro model and pieces


def test_pyro_sites_under_trace():
    sc = scenario()
    model = JammerModel(sc, radius_prior_m=[40.0, 50.0], power_prior_w={0.2: 0.3, 1.0: 0.7})
    xy = torch.tensor(path((400, 500), (600, 500)))
    tr = poutine.trace(model).get_trace(xy)
    assert {"radius_m", "power_w", "jammer_xy", "sinr_db"} <= set(tr.nodes)
    assert tr.nodes["jammer_xy"]["value"].shape == (2,)
    assert tr.nodes["sinr_db"]["value"].shape == (len(xy),)
    assert float(tr.nodes["power_w"]["value"]) in (0.2, 1.0)
    # Vectorised over particles at dim -2 (the step plate is dim -1).
    n = 7
    with pyro.plate("particles", n, dim=-2):
        tr = poutine.trace(model).get_trace(xy)
    assert tr.nodes["jammer_xy"]["value"].shape == (n, 1, 2)
    assert tr.nodes["radius_m"]["value"].shape == (n, 1)
    assert tr.nodes["sinr_db"]["value"].shape == (n, len(xy))
    # Conditioning on an observed trace: the site's log-probability is the fast
    # batched likelihood.
    truth = scenario([{"position": [500.0, 510.0], "power_w": 1.0}])
    z = torch.tensor(simulate_sinr(truth, xy.numpy(), np.random.default_rng(0)))
    cond = poutine.condition(model, data={"sinr_db": z})
    with pyro.plate("particles", n, dim=-2):
        tr = poutine.trace(cond).get_trace(xy)
    tr.compute_log_prob()
    site_ll = tr.nodes["sinr_db"]["log_prob"].sum(-1)
    jam = tr.nodes["jammer_xy"]["value"].reshape(n, 2)
    r = tr.nodes["radius_m"]["value"].reshape(n)
    p = tr.nodes["power_w"]["value"].reshape(n)
    fast = model.log_likelihood(
        jam, r, p, xy, z, model.channel.signal_w(xy), torch.full((len(xy),), model.noise_w)
    )
    torch.testing.assert_close(fast, site_ll, rtol=1e-8, atol=1e-8)
    # Discrete type priors carry their probabilities.
    lp = tr.nodes["power_w"]["fn"].log_prob(torch.tensor([[0.2, 1.0]], dtype=torch.float64))
    assert lp.shape == (n, 2)
    torch.testing.assert_close(lp[0].exp(), torch.tensor([0.3, 0.7], dtype=torch.float64))


def test_vectorized_importance_weights_are_prior_times_likelihood_over_guide():
    sc = scenario()
    model = JammerModel(sc)
    xy = torch.tensor(path((400, 500), (460, 500)))
    z = torch.full((len(xy),), 35.0, dtype=torch.float64)
    z[-1] = -5.0

    def guide(path_xy, sinr_db=None, signal_w=None, base_w=None):
        r = pyro.sample("radius_m", model.radius_prior.distribution())
        pyro.sample("power_w", model.power_prior.distribution())
        pyro.sample("jammer_xy", _EntryProposal(path_xy[-1], r, 0.0, 1.0))

    n = 200
    lw, mtr, gtr = vectorized_importance_weights(
        model, guide, xy, z, num_samples=n, max_plate_nesting=1
    )
    jam = gtr.nodes["jammer_xy"]["value"].reshape(n, 2)
    r = gtr.nodes["radius_m"]["value"].reshape(n)
    p = gtr.nodes["power_w"]["value"].reshape(n)
    ll = model.log_likelihood(
        jam, r, p, xy, z, model.channel.signal_w(xy), torch.full((len(xy),), model.noise_w)
    )
    log_q = _EntryProposal(xy[-1], r, 0.0, 1.0).log_prob(jam)
    expected = model.log_prior_position(jam) + ll - log_q  # type priors cancel
    torch.testing.assert_close(lw, expected, rtol=1e-7, atol=1e-6)


def test_entry_proposal_is_a_density():
    # Integrates to one on a fine grid, for the sector-plus-defensive mixture.
    r = torch.tensor(50.0, dtype=torch.float64)
    q = _EntryProposal(torch.tensor([0.0, 0.0]), r, 0.3, 1.0, defensive_prob=0.1)
    h = 0.1
    g = torch.arange(-53.0, 53.0, h, dtype=torch.float64) + h / 2
    gx, gy = torch.meshgrid(g, g, indexing="ij")
    dens = q.log_prob(torch.stack([gx, gy], -1)).exp()
    assert float(dens.sum()) * h * h == pytest.approx(1.0, abs=0.01)
    # Samples fall in the support.
    torch.manual_seed(0)
    s = q.sample((2000,))
    assert bool(torch.isfinite(q.log_prob(s)).all())


def test_discrete_values_distribution():
    d = DiscreteValues([0.2, 0.5, 1.0], [1.0, 1.0, 2.0])
    torch.manual_seed(0)
    x = d.expand((4000,)).sample()
    assert set(np.unique(x.numpy())) == {0.2, 0.5, 1.0}
    assert float((x == 1.0).double().mean()) == pytest.approx(0.5, abs=0.03)
    with pytest.raises(ValueError, match="support"):  # validation is on in tests
        d.log_prob(torch.tensor(0.7, dtype=torch.float64))
    quiet = DiscreteValues([0.2, 0.5, 1.0], validate_args=False)
    assert float(quiet.log_prob(torch.tensor(0.7, dtype=torch.float64))) == -math.inf
    assert d.enumerate_support().tolist() == [0.2, 0.5, 1.0]


def test_predicted_sinr_matches_channel():
    jams = [
        {"position": [480.0, 500.0], "power_w": 0.5},
        {"position": [560.0, 530.0], "power_w": 1.0, "radius_m": 40.0},
    ]
    for jamming in ("gated", "physical"):
        sc = scenario(jams, jamming=jamming)
        ch = Channel(sc)
        xy = torch.tensor(path((400, 510), (640, 510)))
        truth = ch.evaluate(xy).sinr_db
        jxy = ch.jammer_xy0.expand(3, -1, -1)  # particles x jammers x 2
        out = predicted_sinr_db(
            Channel(scenario(jamming=jamming)),
            xy,
            jxy,
            ch.jammer_radius_m.expand(3, -1),
            ch.jammer_power_w.expand(3, -1),
        )
        assert out.shape == (3, len(xy))
        torch.testing.assert_close(out, truth.expand(3, -1), rtol=0, atol=1e-9)


def test_systematic_resampling_keeps_contiguous_shares():
    g = torch.Generator().manual_seed(0)
    n = 1000
    lw = torch.randn(n, generator=g, dtype=torch.float64) * 2
    order = torch.argsort(torch.rand(n, generator=g))
    w = torch.softmax(lw, 0)
    first = order[:400]
    for _ in range(20):
        idx = systematic_resample(lw, g, order)
        kept = torch.isin(idx, first).sum().item()
        assert abs(kept - n * float(w[first].sum())) <= 1.0


# ------------------------------------------------------------------ calibration


@pytest.mark.statistical
def test_sbc_loose(capsys):
    # 30 draws: the binomial sd of a 90% coverage is 0.055 and of a 50% one 0.09;
    # bounds at ~3.5 sd keep the false-failure rate below 1e-3 for a calibrated
    # posterior while catching a grossly over-confident one. The benchmark runs
    # 200 draws against the tight targets.
    out = sbc(30, n_particles=500, seed=0)
    with capsys.disabled():
        print(
            f"\nSBC(30): coverage_50={out['coverage_50']:.2f} coverage_90={out['coverage_90']:.2f} "
            f"pvalue_min={out['pvalue_min']:.3f} median_error={out['median_error_star_m']:.2f} m"
        )
    assert out["n_failed"] == 0
    assert out["coverage_90"] >= 0.7
    assert 0.2 <= out["coverage_50"] <= 0.8
    assert out["pvalue_min"] > 1e-3


def test_estimates_fit_the_run_record_schema():
    from gdbn.inference.records import JammerEstimate

    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}])
    xy = path((380, 500), (640, 500), (640, 640), (520, 640), (520, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    loc = JammerLocaliser(sc, 200, seed=0)
    fly(loc, xy, z)
    for est in loc.estimates():
        JammerEstimate(**{k: est[k] for k in ("position", "radius_m", "power_w", "position_cov")})
    hist = loc.history
    assert hist and {"tracker", "step", "ess", "mean", "cov", "theta_star"} <= set(hist[-1])


def test_merged_duplicate_keeps_indices_valid():
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}])
    xy = path((380, 500), (640, 500), (640, 640), (520, 640), (520, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    loc = JammerLocaliser(sc, 200, seed=0)
    fly(loc, xy, z)
    # A duplicate of tracker 0 (as a spurious spawn would make) is merged into it.
    import copy

    loc._trackers.append(copy.deepcopy(loc._trackers[0]))
    assert loc.n_trackers == 2
    events = loc._merge()
    assert events == [{"event": "merge", "tracker": 1, "into": 0}]
    assert loc.n_trackers == 1 and [e["tracker"] for e in loc.estimates()] == [0]
    loc.posterior(1)  # still addressable
    more = path((520, 380), (520, 300))
    fly(loc, more, simulate_sinr(sc, more, np.random.default_rng(1)))
    assert loc.n_trackers == 1


def test_model_mismatch_does_not_trigger_a_move_every_block():
    # Observations 6 dB below nominal near a localised jammer fit no particle;
    # a forced move can not repair that, so it is rate-limited.
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 0.5}])
    xy = path((380, 500), (640, 500), (640, 640), (520, 640), (520, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(0))
    loc = JammerLocaliser(sc, 200, seed=0)
    fly(loc, xy, z)
    rescues = loc.n_rescues_
    ring = np.array([TRUTH + 58 * np.array([np.cos(a), np.sin(a)]) for a in np.linspace(0, 6, 350)])
    nominal = Channel(scenario()).nominal_sinr_db(torch.tensor(ring)).numpy()
    fly(loc, ring, nominal - 5.0)
    assert loc.n_rescues_ - rescues <= len(ring) // (4 * loc.block_size) + 1


@pytest.mark.parametrize("heading", [None, (1.0, 0.0)])
def test_mission_starting_inside_a_disk(heading):
    # No nominal observation before the first jammed one: the detection guide
    # falls back to the whole disk (or a sector along the given heading, with
    # the defensive disk keeping the importance sampler proper).
    sc = scenario([{"position": TRUTH.tolist(), "power_w": 1.0}])
    xy = path((480, 510), (640, 510), (640, 640), (520, 640), (520, 380))
    z = simulate_sinr(sc, xy, np.random.default_rng(7))
    loc = JammerLocaliser(sc, 1000, seed=7)
    loc.observe(xy[0], z[0], 0, heading=heading)
    assert loc.n_trackers == 1
    for t in range(1, len(xy)):
        loc.observe(xy[t], z[t], t)
    loc.flush()
    (est,) = loc.estimates()
    assert math.dist(est["position"], TRUTH) < 5.0 and est["power_w"] == 1.0
