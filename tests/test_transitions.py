import json

import networkx as nx
import numpy as np
import pytest
import torch

from gdbn._checks import NotFittedError
from gdbn.transitions import TransitionTable, run_lengths, sample_categorical

P = torch.tensor([[0.80, 0.15, 0.05], [0.10, 0.70, 0.20], [0.30, 0.30, 0.40]], dtype=torch.float64)
PI = torch.tensor([0.5, 0.3, 0.2], dtype=torch.float64)


@pytest.mark.statistical
def test_recovers_known_chain():
    # 400 sequences x 250 steps ~ 1e5 transitions, >= 2e4 from every letter.
    # Each fitted entry is a binomial proportion with standard error
    # sqrt(p (1 - p) / N_i) <= 0.0035; the bound below is 5 standard errors
    # plus the prior's bias K c / N_i, so a false failure has probability
    # < 1e-5 for the 9 entries (and the seed is fixed anyway).
    g = torch.Generator().manual_seed(0)
    truth = TransitionTable.from_probs(P, PI)
    seqs = truth.sample(250, n_sequences=400, generator=g)
    fitted = TransitionTable(concentration=1.0).fit(list(seqs))
    N = fitted.counts_.sum(-1, keepdim=True)
    tol = 5 * torch.sqrt(P * (1 - P) / N) + 3.0 / N
    assert ((fitted.probs_ - P).abs() < tol).all()
    # initial letters: 400 draws, standard error <= 0.025
    assert (fitted.initial_probs_ - PI).abs().max() < 0.1
    assert fitted.probs_.dtype == torch.float64


def test_counts_and_dirichlet_smoothing():
    table = TransitionTable(n_letters=3, concentration=0.5).fit([[0, 0, 1], [1, 0]])
    expected_counts = torch.tensor([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    torch.testing.assert_close(table.counts_, expected_counts.double())
    torch.testing.assert_close(table.probs_[0], torch.tensor([1.5, 1.5, 0.5]).double() / 3.5)
    torch.testing.assert_close(table.probs_[2], torch.full((3,), 1 / 3).double())
    torch.testing.assert_close(table.initial_probs_, torch.tensor([1.5, 1.5, 0.5]).double() / 3.5)
    torch.testing.assert_close(table.probs_.sum(-1), torch.ones(3).double())


def test_maximum_likelihood_and_inferred_n_letters():
    table = TransitionTable(concentration=0.0).fit([np.array([0, 1, 1, 3])])
    assert table.n_letters_ == 4
    torch.testing.assert_close(table.probs_[1], torch.tensor([0.0, 0.5, 0.0, 0.5]).double())
    torch.testing.assert_close(table.probs_[2], torch.full((4,), 0.25).double())  # unseen row


@pytest.mark.parametrize(
    ("seqs", "kwargs", "match"),
    [
        ([[0, 1, 5]], {"n_letters": 3}, r"sequences\[0\] must hold letters in \[0, 3\)"),
        ([[0.0, 1.0]], {}, r"sequences\[0\] must be a 1-D integer array"),
        ([[]], {}, "at least one non-empty sequence"),
        (np.array([0, 1, 2]), {}, "wrap it in a list"),
        ([[-1, 0]], {}, "must hold letters"),
    ],
)
def test_sequence_validation(seqs, kwargs, match):
    with pytest.raises(ValueError, match=match):
        TransitionTable(**kwargs).fit(seqs)


def test_parameter_validation():
    with pytest.raises(ValueError, match="concentration must be in"):
        TransitionTable(concentration=-1.0).fit([[0, 1]])
    with pytest.raises(TypeError, match="dtype must be a floating torch.dtype"):
        TransitionTable(dtype=torch.int64).fit([[0, 1]])
    with pytest.raises(NotFittedError):
        TransitionTable().predictive(0)
    with pytest.raises(ValueError, match="probs rows must sum to 1"):
        TransitionTable.from_probs([[0.5, 0.2], [0.5, 0.5]])


def test_log_prob_matches_manual_sum():
    table = TransitionTable.from_probs(P, PI)
    seq = torch.tensor([0, 0, 1, 2, 2, 0])
    manual = torch.log(PI[0]) + sum(
        torch.log(P[a, b]) for a, b in zip(seq[:-1], seq[1:], strict=True)
    )
    torch.testing.assert_close(table.log_prob(seq), manual)
    batch = torch.stack([seq, seq.flip(0)])
    lp = table.log_prob(batch)
    assert lp.shape == (2,)
    torch.testing.assert_close(lp[0], manual)
    with pytest.raises(ValueError, match=r"sequence must lie in \[0, 3\)"):
        table.log_prob(torch.tensor([0, 3]))


def test_predictive_is_batched_categorical():
    table = TransitionTable.from_probs(P, PI)
    d = table.predictive(torch.tensor([[0, 1], [2, 2]]))
    assert isinstance(d, torch.distributions.Categorical)
    assert d.batch_shape == (2, 2)
    torch.testing.assert_close(d.probs[1, 0], P[2])


def test_duration_histogram_counts_completed_stays():
    # stays: 0 x3 (completed), 1 x2 (completed), 0 x1 (censored: sequence ends)
    table = TransitionTable(durations=True, duration_concentration=0.0).fit([[0, 0, 0, 1, 1, 0]])
    assert table.max_stay_.tolist() == [3, 2]
    assert table.durations_.tolist() == [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
    # The only completed stay of letter 0 lasted 3 steps: never leave before.
    torch.testing.assert_close(table.hazard_[0], torch.tensor([0.0, 0.0, 1.0]).double())


def test_hazard_grows_to_one_at_longest_stay():
    g = torch.Generator().manual_seed(1)
    seqs = TransitionTable.from_probs(P, PI).sample(200, n_sequences=30, generator=g)
    table = TransitionTable(durations=True).fit(list(seqs))
    h = table.hazard_
    assert (h[:, 1:] >= h[:, :-1]).all()  # monotone_hazard=True
    for i in range(3):
        T_i = int(table.max_stay_[i])
        assert h[i, T_i - 1] == 1.0
        rows = table.transition_probs_given_duration(torch.tensor(i), torch.arange(1, T_i + 5))
        torch.testing.assert_close(rows.sum(-1), torch.ones(T_i + 4).double())
        # past the longest stay seen, the letter is always left
        assert (rows[T_i - 1 :, i] == 0).all()
        # early on, the hazard of a geometric stay is close to 1 - P_ii
        assert abs(float(h[i, 0]) - float(1 - P[i, i])) < 0.1


def test_duration_rows_and_log_prob_agree():
    g = torch.Generator().manual_seed(2)
    seqs = TransitionTable.from_probs(P, PI).sample(60, n_sequences=20, generator=g)
    table = TransitionTable(durations=True, monotone_hazard=False).fit(list(seqs))
    seq = seqs[0]
    tau = run_lengths(seq)
    manual = torch.log(table.initial_probs_[seq[0]])
    for t in range(1, len(seq)):
        row = table.transition_probs_given_duration(seq[t - 1], tau[t - 1])
        manual = manual + torch.log(row[seq[t]])
    torch.testing.assert_close(table.log_prob(seq, use_durations=True), manual)


def test_sampling_with_durations_never_outstays_training():
    g = torch.Generator().manual_seed(3)
    table = TransitionTable(durations=True).fit([[0, 0, 1, 1, 1, 2, 0, 0, 2, 2, 1, 0]])
    seqs = table.sample(200, n_sequences=50, generator=g, use_durations=True)
    tau = run_lengths(seqs)
    for i in range(3):
        assert tau[seqs == i].max() <= table.max_stay_[i]


def test_transition_probs_given_duration_requires_durations():
    table = TransitionTable().fit([[0, 1, 0]])
    with pytest.raises(NotFittedError, match="durations=True"):
        table.transition_probs_given_duration(0, 1)


def test_from_probs_with_durations():
    hist = torch.tensor([[0.0, 4.0], [2.0, 0.0]])
    table = TransitionTable.from_probs(
        [[0.5, 0.5], [0.5, 0.5]], durations=hist, duration_concentration=0.0
    )
    assert table.max_stay_.tolist() == [2, 1]
    torch.testing.assert_close(table.hazard_, torch.tensor([[0.0, 1.0], [1.0, 1.0]]).double())
    torch.testing.assert_close(table.jump_probs_, torch.tensor([[0.0, 1.0], [1.0, 0.0]]).double())


def test_run_lengths_and_sample_categorical():
    assert run_lengths(torch.tensor([3, 3, 1, 1, 1, 3])).tolist() == [1, 2, 1, 2, 3, 1]
    g = torch.Generator().manual_seed(0)
    draws = sample_categorical(torch.tensor([0.2, 0.0, 0.8]).double().expand(20000, 3), g)
    counts = torch.bincount(draws, minlength=3)
    assert counts[1] == 0
    assert abs(counts[2].item() / 20000 - 0.8) < 0.02  # 7 standard errors


def test_prior_floor_equals_unobserved_entries():
    table = TransitionTable(n_letters=4, concentration=0.7).fit([[0, 1, 1, 2, 0, 1], [2, 2]])
    unseen = table.counts_ == 0
    floor = table.prior_floor_[:, None].expand(4, 4)
    # Bit for bit, so that to_networkx's strict ">" drops exactly these edges.
    assert torch.equal(table.probs_[unseen], floor[unseen])
    assert (table.probs_[~unseen] > floor[~unseen]).all()
    torch.testing.assert_close(table.prior_floor_[3], torch.tensor(0.25).double())  # unseen row
    ml = TransitionTable(concentration=0.0).fit([[0, 1, 1]])
    assert ml.prior_floor_.tolist() == [0.0, 0.0]
    assert TransitionTable.from_probs(P, PI).prior_floor_.tolist() == [0.0, 0.0, 0.0]


def test_to_networkx_letter_graph():
    table = TransitionTable(n_letters=4, concentration=1.0).fit([[0, 1, 1, 2, 0, 1], [2, 2]])
    g = table.to_networkx()
    assert isinstance(g, nx.DiGraph) and sorted(g.nodes) == [0, 1, 2, 3]
    observed = {tuple(ij) for ij in torch.nonzero(table.counts_).tolist()}
    assert set(g.edges) == observed  # the prior's floor is not an edge
    for i, j, w in g.edges(data="weight"):
        assert w == float(table.probs_[i, j]) and g.edges[i, j]["count"] == table.counts_[i, j]
    assert g.nodes[0]["initial"] == float(table.initial_probs_[0])
    assert not nx.has_path(g, 0, 3)  # letter 3 was never visited
    # Known probabilities: every positive entry is an edge; a threshold prunes.
    known = TransitionTable.from_probs(P, PI).to_networkx()
    assert known.number_of_edges() == 9
    assert set(TransitionTable.from_probs(P, PI).to_networkx(threshold=0.25).edges) == {
        (0, 0),
        (1, 1),
        (2, 0),
        (2, 1),
        (2, 2),
    }
    with pytest.raises(ValueError, match=r"threshold must be in \[0.0, 1.0\]; got 2"):
        table.to_networkx(threshold=2)


@pytest.mark.parametrize("durations", [False, True])
def test_state_dict_round_trip(durations):
    g = torch.Generator().manual_seed(4)
    seqs = list(TransitionTable.from_probs(P, PI).sample(80, n_sequences=10, generator=g))
    table = TransitionTable(concentration=0.3, durations=durations, dtype=torch.float64).fit(seqs)
    arrays, config = table.state_dict()
    text = json.dumps(config, allow_nan=False)
    assert config["kind"] == "TransitionTable" and config["schema"] == 1
    assert config["params"]["dtype"] == {"torch.dtype": "float64"}
    again = TransitionTable.from_state_dict(arrays, json.loads(text))
    assert again.get_params() == table.get_params()
    names = [
        "counts_",
        "initial_counts_",
        "probs_",
        "initial_probs_",
        "jump_probs_",
        "prior_floor_",
    ]
    if durations:
        names += ["durations_", "max_stay_", "hazard_"]
        assert set(arrays) == {n.rstrip("_") for n in names}
        assert again.max_duration_ == table.max_duration_
    for name in names:
        assert torch.equal(getattr(again, name), getattr(table, name)), name
    seq = seqs[0]
    assert torch.equal(again.log_prob(seq, durations), table.log_prob(seq, durations))
    draw = [
        t.sample(30, 5, generator=torch.Generator().manual_seed(9), use_durations=durations)
        for t in (table, again)
    ]
    assert torch.equal(draw[0], draw[1])
    assert set(again.to_networkx().edges) == set(table.to_networkx().edges)


def test_from_state_dict_checks_its_input():
    arrays, config = TransitionTable(n_letters=3).fit([[0, 1, 2, 1]]).state_dict()
    with pytest.raises(ValueError, match=r"config\['kind'\] must be 'TransitionTable'"):
        TransitionTable.from_state_dict(arrays, {**config, "kind": "GrowingNeuralGas"})
    with pytest.raises(ValueError, match=r"config\['schema'\] must be 1 .*got '1'"):
        TransitionTable.from_state_dict(arrays, {**config, "schema": "1"})
    with pytest.raises(ValueError, match=r"missing \['prior_floor'\]"):
        TransitionTable.from_state_dict(
            {k: v for k, v in arrays.items() if k != "prior_floor"}, config
        )
    with pytest.raises(ValueError, match=r"arrays\['probs'\] must have shape \(3, 3\)"):
        TransitionTable.from_state_dict({**arrays, "probs": torch.ones(2, 2)}, config)


def test_from_probs_keeps_given_counts():
    counts = torch.tensor([[3.0, 1.0, 0.0], [0.0, 2.0, 2.0], [1.0, 1.0, 1.0]])
    table = TransitionTable.from_probs(P, PI, counts=counts, initial_counts=[2.0, 0.0, 1.0])
    assert torch.equal(table.counts_, counts.double())
    assert table.initial_counts_.tolist() == [2.0, 0.0, 1.0]
    with pytest.raises(ValueError, match=r"counts must be non-negative of shape \(3, 3\)"):
        TransitionTable.from_probs(P, PI, counts=torch.ones(2, 3))


def test_score_is_mean_sequence_log_likelihood():
    table = TransitionTable.from_probs(P, PI)
    seqs = [torch.tensor([0, 1, 2]), torch.tensor([2, 2, 0, 0, 1])]
    expected = (table.log_prob(seqs[0]) + table.log_prob(seqs[1])) / 2
    assert table.score(seqs) == pytest.approx(float(expected), rel=1e-12)
