"""Adapt a trained recognizer to a few new speakers: K clips each, held-out accuracy before and after.

Split (:func:`split_per_speaker`): each speaker's clips (``speaker_of``) in one seeded
order; the first ``K`` are trained on and the last ``H`` held out (``H`` defaults to
all the others).  With a fixed ``H`` the held-out clips do not depend on ``K``, so
runs for several ``K`` score the same clips (``bench/finetune.py`` does this).

Training is a short, low-learning-rate continuation of the model file as it is
(:class:`navir_avsr.training.trainer.TrainConfig` with ``finetune=``): a shipped model is QAT,
so this is QAT fine-tuning that keeps the activation ranges it was calibrated with
(a few clips would calibrate worse ones); a float ``.pt`` gets a float fine-tune.
The run is a fixed number of optimizer steps whatever ``K`` is, so a small ``K``
is not also a shorter run.  ``K = 0`` trains nothing: the "after" figures are the
"before" ones.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navir_avsr.data.corpora import ClipCorpus, CorpusError, speakers_in
from navir_avsr.media.clip import Clip, atomic_write

__all__ = ["FinetuneConfig", "CorpusView", "split_per_speaker", "finetune", "file_digest"]


@dataclass(frozen=True)
class FinetuneConfig:
    """One fine-tuning run.

    Attributes:
        model: shipped name (``av``, ``audio``, ``video``) or a navir ``.pt``.
        out: run folder (``last.pt``, ``log.jsonl``, ``finetune.json``).
        clips_per_speaker: K, clips of each speaker trained on (0: evaluate only).
        heldout_per_speaker: H, clips of each speaker held out (None: all but the K).
        split: the corpus split the speakers' clips come from (``all`` for new recordings).
        steps: optimizer steps (at least; whole epochs are run).
        lr: peak learning rate (a tenth of training's, or less: the model is already good).
        batch: clips per step (fewer when there are fewer training clips).
        noise_train: ``clean`` or ``noisy`` (machinery augmentation, as the shipped models trained).
        noise: augmentation and evaluation noise spec.
        eval_snr_db: SNR of the held-out evaluation (None: clean).
        seed: the per-speaker order, augmentation and evaluation noise.
        threads: torch threads.
    """

    model: str = "av"
    out: str = "runs/finetune"
    clips_per_speaker: int = 20
    heldout_per_speaker: int | None = None
    split: str = "all"
    steps: int = 100
    lr: float = 3e-4
    batch: int = 8
    noise_train: str = "noisy"
    noise: str = "machinery"
    eval_snr_db: float | None = None
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        if self.clips_per_speaker < 0:
            raise ValueError(f"clips_per_speaker must be >= 0, got {self.clips_per_speaker}")
        if self.heldout_per_speaker is not None and self.heldout_per_speaker < 1:
            raise ValueError(f"heldout_per_speaker must be >= 1, got {self.heldout_per_speaker}")
        if self.steps < 1 or self.batch < 1:
            raise ValueError("steps and batch must be at least 1")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.noise_train not in ("clean", "noisy"):
            raise ValueError(f"noise_train must be clean or noisy, got {self.noise_train!r}")


class CorpusView:
    """A :class:`~navir_avsr.data.corpora.ClipCorpus` over fixed train and test items of another corpus.

    ``items("train")`` and ``items("test")`` (any protocol; ``unseen`` and ``overlapped``
    name the test split) are the given lists, ``all`` both; clips load from ``base``.
    """

    def __init__(self, base: ClipCorpus, train: Sequence[Any], test: Sequence[Any]) -> None:
        self.base = base
        self.grammar = base.grammar
        self.train, self.test = list(train), list(test)

    def items(self, split: str = "train", protocol: str = "unseen") -> list[Any]:
        from navir_avsr.data.corpus import resolve_split

        split, _ = resolve_split(split, protocol)
        return {"train": self.train, "test": self.test, "all": self.train + self.test}[split]

    def load(self, item: Any) -> Clip:
        return self.base.load(item)

    def speaker_of(self, item: Any) -> str:
        return self.base.speaker_of(item)


def split_per_speaker(corpus: ClipCorpus, items: Sequence[Any], k: int, heldout: int | None = None,
                      seed: int = 0) -> tuple[list[Any], list[Any]]:
    """Per speaker, the first ``k`` clips of a seeded order to train on and the last ``heldout`` to test.

    Returns:
        (train items, held-out items), each grouped by speaker in order of appearance.

    Raises:
        CorpusError: a speaker with too few clips for ``k`` training and at least one
            (or ``heldout``) held-out clip, naming the speakers.
    """
    train, test, short = [], [], []
    for speaker in speakers_in(corpus, items):
        own = [it for it in items if corpus.speaker_of(it) == speaker]
        rng = np.random.default_rng([seed, int(hashlib.sha1(speaker.encode()).hexdigest()[:8], 16)])
        order = rng.permutation(len(own))
        h = len(own) - k if heldout is None else heldout
        if h < 1 or k + h > len(own):
            short.append(f"{speaker} ({len(own)})")
            continue
        train += [own[i] for i in order[:k]]
        test += [own[i] for i in order[len(own) - h:]]
    if short:
        need = f"{k} + {heldout}" if heldout is not None else f"more than {k}"
        raise CorpusError(f"speakers with too few clips for {need} per speaker (clips they have): {', '.join(short)}")
    if not test:
        raise CorpusError("no clips to hold out")
    return train, test


def file_digest(path: str | os.PathLike) -> str:
    """The first 12 hex digits of a file's SHA-256 (which model file a figure was measured on)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:12]


def finetune(cfg: FinetuneConfig, corpus: ClipCorpus, *, progress: bool = True,
             log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Split, evaluate the model on the held-out clips, fine-tune on the K-per-speaker clips, evaluate again.

    Writes ``cfg.out/finetune.json`` (and, for ``K > 0``, the fine-tuned ``cfg.out/last.pt``).

    Returns:
        ``before`` and ``after`` (:func:`navir_avsr.training.evaluate.evaluate` dicts on the same held-out
        clips), the model file and its digest, the speakers, clip counts, steps and wall time.

    Raises:
        CorpusError: too few clips per speaker (see :func:`split_per_speaker`).
        ModelFileError: an unknown or unreadable model.
        ValueError: a model of another grammar than the corpus's.
    """
    import time

    from navir_avsr.lang.grammar import grammar_key
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.model.recognizer import Recognizer, model_path

    from .evaluate import evaluate
    from .trainer import TrainConfig, Trainer

    src = model_path(cfg.model)
    blob = load_model_file(src)
    modality = blob["config"]["model"]["modality"]
    if blob["config"].get("grammar", "navir") != grammar_key(corpus.grammar):
        raise ValueError(f"{cfg.model} decodes the {blob['config'].get('grammar', 'navir')!r} grammar; this corpus "
                         f"speaks {grammar_key(corpus.grammar)!r}")
    items = corpus.items(cfg.split)
    if modality != "audio":
        items = [it for it in items if getattr(it, "has_video", True)]
    train_items, test_items = split_per_speaker(corpus, items, cfg.clips_per_speaker, cfg.heldout_per_speaker,
                                                cfg.seed)
    view = CorpusView(corpus, train_items, test_items)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)

    def score(model: str | os.PathLike) -> dict:
        rec = Recognizer.load(model, threads=cfg.threads)
        return evaluate(rec, view, split="test", snr_db=cfg.eval_snr_db, noise=cfg.noise, seed=cfg.seed,
                        progress=progress)

    t0 = time.perf_counter()
    before = score(src)
    log(f"before: command accuracy {before['command_accuracy']:.4f}, WER {before['wer']:.4f} "
        f"on {before['n']} held-out clips")
    steps, tuned = 0, None
    if train_items:
        batch = min(cfg.batch, len(train_items))
        per_epoch = math.ceil(len(train_items) / batch)
        tc = TrainConfig(modality=modality, finetune=str(src), out=str(out), epochs=math.ceil(cfg.steps / per_epoch),
                         batch=batch, lr=cfg.lr, warmup=max(1, cfg.steps // 10), val_count=0,
                         noise_train=cfg.noise_train, noise=cfg.noise, noise_bank=64, seed=cfg.seed, save_every=0,
                         threads=cfg.threads)
        trainer = Trainer(tc, corpus=view, progress=progress)
        trainer.run()
        steps, tuned = trainer.step, trainer.save("last.pt")
        after = score(tuned)
        log(f"after {steps} steps on {len(train_items)} clips: command accuracy {after['command_accuracy']:.4f}, "
            f"WER {after['wer']:.4f}")
    else:
        after = before
    result = {"model": str(src), "model_sha256": file_digest(src), "modality": modality,
              "finetuned": None if tuned is None else str(tuned),
              "speakers": speakers_in(corpus, test_items), "train_clips": len(train_items),
              "heldout_clips": len(test_items), "steps": steps, "config": asdict(cfg),
              "before": before, "after": after, "wall_s": round(time.perf_counter() - t0, 1)}
    atomic_write(out / "finetune.json", lambda p: Path(p).write_text(json.dumps(result, indent=2, default=str) + "\n"))
    return result
