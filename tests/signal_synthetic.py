"""Synthetic SINR streams and a small fitted signal dictionary, for the signal model tests.

Importable by name (it is not a test module); run as a script
(``python tests/signal_synthetic.py 200``) it fits the dictionary in a fresh
process, enumerates ``J_t`` and the letters of a 200-step trace and prints
what the enumeration-memory test checks, as JSON. Streams look like
the generator's: nominal SINR around 35 dB with a slow swing, jammer crossings
of 20-50 steps around -5 dB, 1 dB measurement noise.
"""

from __future__ import annotations

import json
import resource
import sys

import numpy as np


def synthetic_streams(n: int = 30, T: int = 400, seed: int = 0) -> list[np.ndarray]:
    """Return ``n`` arrays of shape (T, 2) holding ``[sinr_db, jammed]``, one or two crossings."""
    rng = np.random.default_rng(seed)
    out = []
    steps = np.arange(T)
    for _ in range(n):
        jam = np.zeros(T)
        for _ in range(rng.integers(1, 3)):
            a = rng.integers(20, T - 60)
            jam[a : a + rng.integers(20, 50)] = 1.0
        nominal = 35.0 + 3.0 * np.sin(steps / 40.0 + rng.uniform(0.0, 6.0))
        jammed = -5.0 + 2.0 * np.sin(steps / 10.0)
        sinr = np.where(jam > 0, jammed, nominal) + rng.normal(0.0, 1.0, T)
        out.append(np.stack([sinr, jam], axis=-1))
    return out


def fitted_dictionary(seed: int = 0):
    """Return a SignalDictionary fitted (letter level only) on :func:`synthetic_streams`."""
    from gdbn.models.signal import SignalDictionary

    return SignalDictionary(random_state=0, sinr_noise_db=1.0).fit(synthetic_streams(seed=seed))


def _peak_mb() -> float:
    # VmHWM: peak resident set since the last reset through clear_refs.
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _reset_peak() -> bool:
    # Linux >= 4.0: writing 5 to clear_refs resets VmHWM to the current RSS.
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return True


def _exact_log_likelihood(d, s, T):
    # Forward algorithm over the letter chain (J is a function of the letter),
    # emissions log p(x_t | x_{t-1}, S_t), plus the state-free log p(z | x).
    # Pyro's DiscreteHMM's first emission follows one transition, so step 0
    # uses the identity.
    import pyro.distributions as dist
    import torch

    K = d.n_letters_
    eye = torch.eye(K, dtype=torch.float64).log()[None]
    trans = torch.cat([eye, d.table_.probs_.log().expand(T - 1, K, K)])
    loc = torch.cat([d.letter_means_[None], s["x"][:-1, None, :] + d.drift_[None]])
    cov = torch.cat([d.initial_cov_.expand(1, K, 2, 2), d.process_cov_.expand(T - 1, K, 2, 2)])
    hmm = dist.DiscreteHMM(d.table_.initial_probs_.log(), trans, dist.MultivariateNormal(loc, cov))
    z = dist.MultivariateNormal(s["x"], d.observation_cov_).log_prob(s["z"]).sum()
    return float(hmm.log_prob(s["x"]) + z)


def enumeration_report(T: int = 200) -> dict:
    """Enumerate ``J_t`` and ``letter_t`` of a T-step trace; report exactness and memory."""
    import torch
    from pyro import poutine
    from pyro.infer import TraceEnum_ELBO, config_enumerate, infer_discrete

    torch.set_num_threads(1)
    d = fitted_dictionary()
    s = d.generate(T, seed=0)
    # VmHWM, not ru_maxrss: the kernel carries the parent's peak into a child
    # started by (v)fork + exec, so under a large pytest process ru_maxrss
    # reported the test session's ~1 GB, not this process's.
    rss_before = _peak_mb()
    if rss_before != rss_before:  # no /proc: ru_maxrss is the best there is
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    reset = _reset_peak()

    def model():
        # Discrete sites only are enumerated: x_t and z_t are observed.
        return d.model(T, s["z"], data={"x": s["x"]})

    enumerated = config_enumerate(model, "parallel")
    loss = TraceEnum_ELBO(max_plate_nesting=0).loss(enumerated, lambda: None)
    trace = poutine.trace(
        infer_discrete(enumerated, first_available_dim=-1, temperature=0)
    ).get_trace()
    J = torch.stack([trace.nodes[f"J_{t}"]["value"] for t in range(T)])
    S = torch.stack([trace.nodes[f"letter_{t}"]["value"] for t in range(T)])
    enum_trace = poutine.trace(poutine.enum(enumerated, first_available_dim=-1)).get_trace()
    n_enumerated = sum(
        1
        for n in enum_trace.nodes.values()
        if n["type"] == "sample" and n["infer"].get("enumerate") == "parallel"
    )
    return {
        "loss": float(loss),
        "exact": _exact_log_likelihood(d, s, T),
        "n_enumerated": n_enumerated,
        "J_agreement": float((J == s["J"]).double().mean()),
        "letter_agreement": float((S == s["letter"]).double().mean()),
        "jammed_steps": int(s["J"].sum()),
        "jammed_recall": float((J[s["J"] == 1] == 1).double().mean()),
        "rss_before_mb": rss_before,
        # the whole process: imports and fit before the reset, enumeration after
        "peak_rss_mb": max(rss_before, _peak_mb()) if reset else rss_before,
        "enumeration_peak_rss_mb": _peak_mb() if reset else None,
    }


if __name__ == "__main__":
    print(json.dumps(enumeration_report(int(sys.argv[1]) if len(sys.argv) > 1 else 200)))
