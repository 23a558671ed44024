"""Decoding: greedy CTC, the constrained beam search and its fallbacks."""

import numpy as np
import pytest

from navir_avsr.lang.grammar import GRID, NAVIR, Command, parse
from navir_avsr.model.decode import BeamDecoder, Vocab, beam_decode, ctc_log_likelihood, greedy_decode, log_softmax

DEC = BeamDecoder(NAVIR, beam=8)
V = Vocab(NAVIR)


def peaked(sentence, n_windows=25, hold=2, high=4.0, low=-4.0, vocab=V, lead=1):
    """Logits that say `sentence`: each word held for `hold` windows, blanks between."""
    L = np.full((n_windows, len(vocab)), low)
    path = [0] * lead
    for i in vocab.encode(sentence):
        path += [i] * hold + [0]
    assert len(path) <= n_windows, "sentence does not fit"
    path += [0] * (n_windows - len(path))
    L[np.arange(n_windows), path] = high
    return L


def test_vocab_ids():
    assert len(V) == len(NAVIR.vocabulary) + 1 == 40
    assert V.blank == 0 and V.id(NAVIR.vocabulary[0]) == 1
    assert V.decode(V.encode("grab the mouse")) == ["grab", "the", "mouse"]
    with pytest.raises(KeyError):
        V.id("banana")
    with pytest.raises(KeyError):
        V.word(0)


@pytest.mark.parametrize("sentence", ["move the blue cube into the box", "grab the mouse", "go home",
                                      "spin the battery clockwise", "put the white ball in the bin"])
def test_recovers_sentence_from_peaked_logits(sentence):
    r = DEC(peaked(sentence))
    assert r.sentence == sentence and r.fallback is None
    assert r.command == parse(sentence)
    g = greedy_decode(peaked(sentence), V)
    assert g.sentence == sentence


def test_beam_score_is_the_ctc_likelihood():
    L = peaked("move the blue cube into the box")
    r = DEC(L)
    assert r.score == pytest.approx(ctc_log_likelihood(log_softmax(L), V.encode(r.sentence)), abs=1e-6)


def test_constraint_fixes_what_greedy_gets_wrong():
    # Window 5 prefers "box" over "cube" a little: greedy follows it into nonsense,
    # the grammar only allows cube/ball after "the blue".
    L = peaked("grab the blue cube", hold=1)
    t = int(np.flatnonzero(L[:, V.id("cube")] > 0)[0])
    L[t, V.id("box")] = 4.5
    g = greedy_decode(L, V)
    assert g.sentence == "grab the blue box" and g.command is None
    r = DEC(L)
    assert r.sentence == "grab the blue cube" and r.command == Command("pick", "blue_cube")


def test_repeated_word_needs_a_blank():
    # "the" ... "the": not adjacent; a held word (repeat) must not become two words.
    L = peaked("move the mouse into the bin", hold=3)
    assert DEC(L).sentence == "move the mouse into the bin"


@pytest.mark.parametrize("seed", range(20))
def test_random_logits_stay_grammatical(seed):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(int(rng.integers(1, 40)), len(V))) * rng.uniform(0.5, 6)
    r = DEC(L)
    assert NAVIR.is_complete(r.words)
    assert r.command == parse(r.sentence)
    assert np.isfinite(r.score) or r.fallback is not None


def test_grid_random_logits_grammatical():
    gd = BeamDecoder(GRID, beam=8)
    rng = np.random.default_rng(0)
    for _ in range(5):
        r = gd(rng.normal(size=(25, len(gd.vocab))) * 3)
        assert GRID.is_complete(r.words) and r.command is None
    s = "set blue at a zero now"
    assert gd(peaked(s, vocab=gd.vocab, hold=1)).sentence == s


def test_truncated_input_extends_the_best_prefix():
    L = peaked("pick up the battery", hold=1)[:5]  # window budget ends before "battery"
    r = BeamDecoder(NAVIR, beam=1)(L)
    assert r.fallback == "extend"
    assert r.words[:3] == ("pick", "up", "the") and NAVIR.is_complete(r.words)
    assert r.command.verb == "pick"


def test_fallback_shortens_and_defaults():
    d = BeamDecoder(NAVIR, beam=4)
    logp = log_softmax(np.zeros((3, len(V))))
    # A prefix outside the grammar (cannot come from the beam, but the fallback must cope).
    r = d._fallback(tuple(V.encode("grab the box")), logp)
    assert r.fallback == "shorten" and r.words[:2] == ("grab", "the") and NAVIR.is_complete(r.words)
    r = d._fallback(tuple(V.encode("box box")), logp)
    assert r.fallback == "shortest" and r.words == next(iter(NAVIR.completions(())))
    # One window cannot hold any sentence (the shortest has 2 words).
    r = d(np.zeros((1, len(V))))
    assert r.fallback is not None and NAVIR.is_complete(r.words)


def test_complete_sentence_survives_pruning():
    """A finished sentence that falls out of the beam is still returned if nothing else completes."""
    L = peaked("go home", n_windows=8, hold=1)
    L[5:, :] = 0.0  # then noise that starts many unfinished prefixes
    L[5:, V.id("move")] = 3.0
    r = BeamDecoder(NAVIR, beam=2)(L)
    assert NAVIR.is_complete(r.words)


def test_bad_logits():
    with pytest.raises(ValueError, match="columns"):
        DEC(np.zeros((5, 7)))
    with pytest.raises(ValueError, match="NaN"):
        DEC(np.full((5, len(V)), np.nan))
    with pytest.raises(ValueError, match="windows"):
        DEC(np.zeros((0, len(V))))


def test_beam_decode_helper_and_greedy_score():
    L = peaked("go up")
    assert beam_decode(L).sentence == "go up"
    assert greedy_decode(L, V).score <= 0
