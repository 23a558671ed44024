"""Evaluate a recognizer on a corpus split under noise: WER (jiwer) and command accuracy.

Noise for evaluation comes from the *test* seed family of the noise source
(training uses the train family), mixed at a fixed SNR over the whole clip.
Optionally the clean speech is first reverberated in a room of a given RT60
(test seed family too) and the lip frames get a camera fault.  The clip sample
(``count``) and every room, noise and fault draw are seeded, so two runs with
the same arguments score the same clips under the same conditions.

Input the recognizer refuses (:class:`RecognitionError`) is scored as wrong:
an empty hypothesis (all words deleted) and no command.  The ground truth is
used only here, to score; it never reaches the recognizer.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from navir_avsr.runtime.versions import versions

__all__ = ["Score", "score", "evaluate", "sample_items"]


@dataclass(frozen=True)
class Score:
    """Corpus-level figures.

    Attributes:
        wer: word errors (substitutions + deletions + insertions) / reference words.
        command_accuracy: share of clips whose decoded Command equals the spoken one.
        n: clips scored; words: reference words; errors: word errors.
        sentence_accuracy: share of clips decoded word for word.
    """

    wer: float
    command_accuracy: float
    sentence_accuracy: float
    n: int
    words: int
    errors: int


def _edits(ref: str, hyp: str) -> int:
    import jiwer

    if not hyp.strip():
        return len(ref.split())  # jiwer refuses empty hypotheses; all words are deleted
    o = jiwer.process_words(ref, hyp)
    return o.substitutions + o.deletions + o.insertions


def score(refs: Sequence[str], hyps: Sequence[str | None], commands_ok: Sequence[bool]) -> Score:
    """Score hypotheses against references (``None`` or ``""``: nothing recognised).

    WER pools edits over the corpus (jiwer's corpus WER), not a mean of
    per-sentence WERs.
    """
    if not (len(refs) == len(hyps) == len(commands_ok)):
        raise ValueError("refs, hyps and commands_ok must have the same length")
    if not refs:
        raise ValueError("nothing to score")
    words = sum(len(r.split()) for r in refs)
    errors = sum(_edits(r, h or "") for r, h in zip(refs, hyps))
    n = len(refs)
    return Score(errors / words, sum(map(bool, commands_ok)) / n,
                 sum(r == (h or "") for r, h in zip(refs, hyps)) / n, n, words, errors)


def sample_items(items: Sequence, count: int | None, seed: int = 0) -> list:
    """A seeded sample of ``count`` items without replacement, in corpus order (all if None)."""
    if count is None or count >= len(items):
        return list(items)
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    idx = np.sort(np.random.default_rng([seed, 0xE7A]).choice(len(items), size=count, replace=False))
    return [items[i] for i in idx]


def evaluate(recognizer, corpus, *, split: str = "unseen", protocol: str = "unseen", snr_db: float | None = None,
             noise: str = "machinery", count: int | None = None, seed: int = 0, progress: bool = False,
             items: Iterable | None = None, reverb: float | None = None,
             video_degrade: str | None = None) -> dict[str, Any]:
    """Recognise ``count`` clips of ``split`` with noise at ``snr_db`` (None: clean) and score them.

    Args:
        recognizer: anything with ``recognize(audio, sample_rate, frames)`` returning an
            object with ``sentence`` and ``command`` (a :class:`navir_avsr.Recognizer`).
        corpus: a :class:`navir_avsr.data.corpora.ClipCorpus` (``items``/``load``/``grammar``); under a
            grammar other than NAVIR (GRID) ``command_accuracy`` is the share of sentences
            decoded word for word.
        noise: noise spec (a name of :data:`~navir_avsr.speech.noise.NOISE_NAMES`, or a path);
            its test family is used.
        reverb: RT60 in seconds of a room drawn per clip (test family) around the clean
            speech before the noise (:func:`navir_avsr.speech.room.add_reverb`); None: dry.
        video_degrade: a camera fault of :data:`navir_avsr.speech.camera.DEGRADATIONS`
            applied to each clip's lip frames after the noise; None: none.

    Returns:
        a JSON-able dict: ``wer``, ``command_accuracy``, ``sentence_accuracy``, ``n``,
        ``rejected`` (inputs the recognizer refused), ``fallbacks``, the settings
        (``snr_db``, ``noise``, ``reverb``, ``video_degrade``, ...), the model's info and
        the versions.

    Raises:
        ValueError: an unknown noise spec or camera fault, or a bad RT60
            (:class:`~navir_avsr.speech.room.RoomError`), before any clip is scored.
    """
    from tqdm.auto import tqdm

    from navir_avsr.data.corpora import describe_corpus
    from navir_avsr.lang.grammar import NAVIR, parse, same_command
    from navir_avsr.model.recognizer import RecognitionError
    from navir_avsr.speech.camera import check_degradation, degrade_clip
    from navir_avsr.speech.noise import add_noise, noise_source
    from navir_avsr.speech.room import add_reverb, check_rt60

    reverb = None if reverb is None else check_rt60(reverb)
    video_degrade = None if video_degrade is None else check_degradation(video_degrade)
    chosen = list(items) if items is not None else sample_items(corpus.items(split, protocol), count, seed)
    source = noise_source(noise, "test") if snr_db is not None else None
    refs, hyps, ok, rejected, fallbacks = [], [], [], 0, 0
    grammar = getattr(corpus, "grammar", NAVIR)
    t0 = time.perf_counter()
    for i, it in enumerate(tqdm(chosen, desc="eval", unit="clip", disable=not progress)):
        # One generator per clip for room, noise and fault, in that order; a condition that is
        # off draws nothing, so dry, clean-lipped runs score the clips earlier versions scored.
        rng = np.random.default_rng([seed, i, 0xD0])
        clip = add_reverb(corpus.load(it), reverb, rng, split="test")
        if source is not None:
            clip = add_noise(clip, source, snr_db, rng)
        clip = degrade_clip(clip, video_degrade, rng)
        try:
            r = recognizer.recognize(clip.audio, clip.sample_rate, clip.frames)
        except RecognitionError:
            rejected += 1
            refs.append(it.sentence), hyps.append(""), ok.append(False)
            continue
        fallbacks += int(getattr(r, "fallback", None) is not None)
        refs.append(it.sentence)
        hyps.append(r.sentence)
        # NAVIR: the decoded Command (synonyms count); other grammars have no command: the sentence.
        ok.append(r.command is not None and r.command == parse(it.sentence) if grammar is NAVIR
                  else same_command(grammar, r.sentence, it.sentence))
    s = score(refs, hyps, ok)
    info = recognizer.info() if hasattr(recognizer, "info") else {"name": type(recognizer).__name__}
    return {
        "wer": s.wer, "command_accuracy": s.command_accuracy, "sentence_accuracy": s.sentence_accuracy,
        "n": s.n, "words": s.words, "word_errors": s.errors, "rejected": rejected, "fallbacks": fallbacks,
        "split": split, "protocol": protocol, "snr_db": snr_db, "noise": noise if snr_db is not None else None,
        "reverb": reverb, "video_degrade": video_degrade,
        "seed": seed, "corpus": describe_corpus(corpus),
        "model": info, "versions": versions(), "seconds": round(time.perf_counter() - t0, 2),
    }


def main_json(result: dict) -> str:
    return json.dumps(result, indent=2)
