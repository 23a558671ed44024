"""CTC decoding: greedy, and the paper's grammar-constrained beam search.

Token ids: 0 is the CTC blank, then ``grammar.vocabulary`` in order, then, for a
model trained on chatter, the filler (:data:`FILLER`: any word outside the
vocabulary) (:class:`Vocab`).  Everything works on log-probabilities (a
log-softmax of the logits is taken first).  The beam search never emits the
filler (no sentence holds it); the greedy reading does, and a reading with the
filler in it says the speaker said words that are not the commands'.

The beam search (paper Section III-G) is a CTC *prefix* beam search: each
hypothesis is a word prefix with two log scores, ending in a blank and ending
in its last word, so that the three transitions of the paper are counted
exactly once per alignment:

* blank: the prefix is unchanged;
* repeat of the last word: absorbed into the same prefix (a word said twice
  in a row needs a blank between, as CTC requires);
* a new word, drawn only from ``grammar.next_words(prefix)``.

Beams are pruned to ``beam`` after each window.  Complete sentences are
tracked throughout: one that drops out of the beam keeps absorbing blanks and
repeats to the last window, so the best complete sentence is never lost to
pruning.  If no hypothesis completes (a truncated clip, a model that stops
early), the best prefix is extended to the nearest sentences (the shortest
completions, ranked by their CTC likelihood); a prefix with no completion is
shortened; at worst the grammar's shortest sentence is returned.  The output
is always a sentence of the grammar.

Speed: legal-next-id lists are memoised per prefix (lazily, so GRID's 64 000
sentences are never enumerated) and scores are plain floats per window: a
3 s clip (25 windows, beam 8) decodes in about 0.5 ms (NAVIR), 1 ms (GRID).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from navir_avsr.lang.grammar import NAVIR, Command, Grammar, parse

__all__ = ["FILLER", "Vocab", "Decoded", "log_softmax", "greedy_decode", "ctc_log_likelihood", "BeamDecoder",
           "beam_decode"]

_NEG = -math.inf

#: The filler token's word: any word outside the grammar's vocabulary (a model trained on chatter).
FILLER: str = "<other>"


class Vocab:
    """Words <-> token ids for a grammar: 0 = blank, then ``grammar.vocabulary`` in order.

    With ``filler``, one more token after them, :data:`FILLER`, that every word outside the
    vocabulary encodes to (its id is :attr:`filler_id`).
    """

    blank: int = 0

    def __init__(self, grammar: Grammar = NAVIR, filler: bool = False):
        self.grammar = grammar
        self.words: tuple[str, ...] = tuple(grammar.vocabulary)
        self._ids = {w: i + 1 for i, w in enumerate(self.words)}
        self.filler_id: int | None = len(self.words) + 1 if filler else None

    @property
    def filler(self) -> bool:
        """Whether the vocabulary has the filler token."""
        return self.filler_id is not None

    def __len__(self) -> int:
        """V, the number of logits the model emits (words + blank, + the filler)."""
        return len(self.words) + 1 + self.filler

    def id(self, word: str) -> int:
        """The word's token; with the filler, a word outside the vocabulary is the filler's."""
        try:
            return self._ids[word]
        except KeyError:
            if self.filler_id is not None:
                return self.filler_id
            raise KeyError(f"{word!r} is not in the {self.grammar.name} vocabulary") from None

    def word(self, token: int) -> str:
        if self.filler_id is not None and token == self.filler_id:
            return FILLER
        if not 1 <= token <= len(self.words):
            raise KeyError(f"token {token} is the blank or out of range (V={len(self)})")
        return self.words[token - 1]

    def encode(self, sentence: str | Sequence[str]) -> list[int]:
        words = sentence.split() if isinstance(sentence, str) else sentence
        return [self.id(w) for w in words]

    def decode(self, ids: Sequence[int]) -> list[str]:
        return [self.word(int(i)) for i in ids]


@dataclass(frozen=True)
class Decoded:
    """A decoding result.

    Attributes:
        sentence: the words, space-separated (always grammatical for the beam search).
        words: the same as a tuple.
        score: log-probability of the sentence under the CTC model (summed
            over alignments for beam results; ``-inf`` if no alignment fits).
        command: the NAVIR :class:`Command` (None for other grammars or for
            an ungrammatical greedy output).
        fallback: ``None`` if a beam hypothesis completed, else ``"extend"``,
            ``"shorten"`` or ``"shortest"``.
    """

    sentence: str
    words: tuple[str, ...]
    score: float
    command: Command | None = None
    fallback: str | None = None


def log_softmax(logits: np.ndarray) -> np.ndarray:
    """Row-wise log-softmax of a (T, V) array (float64)."""
    x = np.asarray(logits, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"expected (windows, V) logits, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("logits hold NaN or infinite values")
    m = x.max(axis=1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(axis=1, keepdims=True))


def _check_v(logp: np.ndarray, vocab: Vocab) -> None:
    if logp.shape[1] != len(vocab):
        raise ValueError(f"logits have {logp.shape[1]} columns but the {vocab.grammar.name} vocabulary needs "
                         f"{len(vocab)} (words + blank)")


def _command(grammar: Grammar, words: Sequence[str]) -> Command | None:
    if grammar is not NAVIR or not grammar.is_complete(words):
        return None
    return parse(" ".join(words))


def greedy_decode(logits: np.ndarray, vocab: Vocab) -> Decoded:
    """Best token per window, repeats collapsed, blanks removed (may be ungrammatical)."""
    logp = log_softmax(logits)
    _check_v(logp, vocab)
    best = logp.argmax(axis=1)
    ids, prev = [], -1
    for t in best.tolist():
        if t != prev and t != Vocab.blank:
            ids.append(t)
        prev = t
    words = tuple(vocab.decode(ids))
    score = float(logp[np.arange(len(best)), best].sum())  # the best path's log-probability
    return Decoded(" ".join(words), words, score, _command(vocab.grammar, words))


def ctc_log_likelihood(logp: np.ndarray, ids: Sequence[int]) -> float:
    """log P(ids | logp) summed over all CTC alignments (forward algorithm)."""
    T = logp.shape[0]
    L = len(ids)
    if L == 0:
        return float(logp[:, 0].sum())
    ext = np.zeros(2 * L + 1, dtype=np.int64)
    ext[1::2] = ids
    S = ext.size
    # s-2 skip allowed onto a word different from the word two states back.
    skip = np.zeros(S, dtype=bool)
    skip[3::2] = ext[3::2] != ext[1:-2:2]
    alpha = np.full(S, _NEG)
    alpha[0] = logp[0, 0]
    alpha[1] = logp[0, ext[1]]
    for t in range(1, T):
        a1 = np.concatenate(([_NEG], alpha[:-1]))
        a2 = np.where(skip, np.concatenate(([_NEG, _NEG], alpha[:-2])), _NEG)
        alpha = np.logaddexp(np.logaddexp(alpha, a1), a2) + logp[t, ext]
    return float(np.logaddexp(alpha[-1], alpha[-2]))


def _lse(a: float, b: float) -> float:
    if a == _NEG:
        return b
    if b == _NEG:
        return a
    if a > b:
        return a + math.log1p(math.exp(b - a))
    return b + math.log1p(math.exp(a - b))


class BeamDecoder:
    """Grammar-constrained CTC prefix beam search with the paper's fallback.

    Args:
        grammar: the language (``NAVIR`` or ``GRID``).
        beam: B, hypotheses kept per window.
        filler: the model emits the filler token too (:class:`Vocab`); no hypothesis takes it.
    """

    def __init__(self, grammar: Grammar = NAVIR, beam: int = 8, filler: bool = False):
        if beam < 1:
            raise ValueError("beam must be at least 1")
        self.grammar = grammar
        self.vocab = Vocab(grammar, filler)
        self.beam = beam
        self._legal: dict[tuple[int, ...], tuple[int, ...]] = {}
        self._complete: dict[tuple[int, ...], bool] = {}

    def legal(self, prefix: tuple[int, ...]) -> tuple[int, ...]:
        """Token ids that may follow ``prefix`` (memoised)."""
        ids = self._legal.get(prefix)
        if ids is None:
            words = self.vocab.decode(prefix)
            ids = tuple(self.vocab.id(w) for w in self.grammar.next_words(words))
            self._legal[prefix] = ids
        return ids

    def complete(self, prefix: tuple[int, ...]) -> bool:
        c = self._complete.get(prefix)
        if c is None:
            c = self._complete[prefix] = self.grammar.is_complete(self.vocab.decode(prefix))
        return c

    def __call__(self, logits: np.ndarray) -> Decoded:
        """Decode (windows, V) logits into a grammatical sentence."""
        logp = log_softmax(logits)
        _check_v(logp, self.vocab)
        B = self.beam
        # (log P ending in blank, log P ending in the last word) per prefix.
        beams: dict[tuple[int, ...], list[float]] = {(): [0.0, _NEG]}
        # Complete sentences pruned from the beam, still absorbing blanks/repeats.
        finished: dict[tuple[int, ...], list[float]] = {}
        for row in logp.tolist():
            lpb = row[0]
            nxt: dict[tuple[int, ...], list[float]] = {}
            for prefix, (lb, lnb) in beams.items():
                tot = _lse(lb, lnb)
                last = prefix[-1] if prefix else -1
                cur = nxt.get(prefix)
                if cur is None:
                    cur = nxt[prefix] = [_NEG, _NEG]
                cur[0] = _lse(cur[0], tot + lpb)
                if prefix:
                    cur[1] = _lse(cur[1], lnb + row[last])
                for c in self.legal(prefix):
                    s = (lb if c == last else tot) + row[c]
                    key = prefix + (c,)
                    e = nxt.get(key)
                    if e is None:
                        nxt[key] = [_NEG, s]
                    else:
                        e[1] = _lse(e[1], s)
            for prefix in list(finished):
                lb, lnb = finished[prefix]
                sc = [_lse(lb, lnb) + lpb, lnb + row[prefix[-1]]]
                e = nxt.get(prefix)
                if e is None:
                    finished[prefix] = sc
                else:  # re-entered from its parent: disjoint alignments, add them up
                    e[0], e[1] = _lse(e[0], sc[0]), _lse(e[1], sc[1])
                    del finished[prefix]
            if len(nxt) > B:
                ranked = sorted(nxt.items(), key=lambda kv: -_lse(*kv[1]))
                beams = dict(ranked[:B])
                for prefix, sc in ranked[B:]:
                    if prefix and self.complete(prefix):
                        finished[prefix] = sc
                if len(finished) > B:
                    finished = dict(sorted(finished.items(), key=lambda kv: -_lse(*kv[1]))[:B])
            else:
                beams = nxt
        done = [(p, _lse(*sc)) for p, sc in beams.items() if p and self.complete(p)]
        done += [(p, _lse(*sc)) for p, sc in finished.items()]
        done = [d for d in done if d[1] > _NEG]
        if done:
            prefix, score = max(done, key=lambda d: d[1])
            return self._result(prefix, score, None)
        best = max(beams.items(), key=lambda kv: _lse(*kv[1]))[0]
        return self._fallback(best, logp)

    def _result(self, prefix: Sequence[int], score: float, fallback: str | None) -> Decoded:
        words = tuple(self.vocab.decode(prefix))
        return Decoded(" ".join(words), words, float(score), _command(self.grammar, words), fallback)

    def _fallback(self, prefix: tuple[int, ...], logp: np.ndarray, max_candidates: int = 64) -> Decoded:
        words = tuple(self.vocab.decode(prefix))
        kind = "extend"
        for cut in range(len(words), -1, -1):
            head = words[:cut]
            cands: list[tuple[str, ...]] = []
            for s in self.grammar.completions(head):
                if cands and len(s) > len(cands[0]):
                    break  # only the nearest (shortest) completions
                cands.append(s)
                if len(cands) >= max_candidates:
                    break
            if cands and cut > 0:
                scored = [(ctc_log_likelihood(logp, self.vocab.encode(s)), s) for s in cands]
                score, best = max(scored, key=lambda x: x[0])
                return self._result(self.vocab.encode(best), score, kind)
            kind = "shorten"
        shortest = next(iter(self.grammar.completions(())))
        ids = self.vocab.encode(shortest)
        return self._result(ids, ctc_log_likelihood(logp, ids), "shortest")


def beam_decode(logits: np.ndarray, grammar: Grammar = NAVIR, beam: int = 8) -> Decoded:
    """One-off :class:`BeamDecoder` call (keep a decoder to reuse its memoised tables)."""
    return BeamDecoder(grammar, beam)(logits)
