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
