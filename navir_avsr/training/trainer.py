"""CTC training of the NAVIR recognizer on a corpus, float then quantization-aware (QAT).

Recipe (paper Sections III and V, docs/reference.md sections 1 and 3):

* CTC over the window sequence of each clip (``torch.nn.functional.ctc_loss``,
  blank 0), AdamW with decoupled weight decay, linear warm-up then cosine decay.
* Noise augmentation (``noise_train="noisy"``): with probability 0.8 a clip
  gets machinery noise from the *train* seed family at an SNR drawn from
  {-15, -10, -5, 0} dB.  Noise draws are precomputed once into a bank (the
  procedural generators cost ~70 ms per 3 s clip, a quarter of a training
  step on this CPU) and each use takes a random bank entry at a random
  offset, so the bank is not a small fixed set of noises.
* Horizontal flip of the lip frames with p=0.5 (the clip as a whole), and
  temporal jitter: each frame is replaced by a neighbour with p=0.05.
* Beyond the paper, a per-clip lip-appearance augmentation (``geom_p``):
  a random affine warp (scale 0.8-1.2 per axis, shift, rotation within 6
  degrees), a gamma change and pixel noise.  With 20 training speakers a
  video model trained on flip and jitter alone fits their lip shapes,
  sizes and textures (100 % on held-out clips of training speakers, 66 % on
  unseen speakers, measured here); the corpus renders speakers with exactly
  such differences, so the model is shown more of them.
* Beyond the paper, a per-clip spectrogram augmentation (``spec_p``):
  vocal-tract-length warping (every band reads the input at its centre
  frequency divided by a factor in 0.88-1.12, as VTLP does on the linear
  frequency axis) and SpecAugment-style masks (two bands of up to 10 mel
  bins, two spans of up to 6 bins).  An audio model trained without it
  reached 96 % on held-out clips of its 40 training voices but 69 % on
  unseen ones, and from 25 % to 100 % by voice: the voices differ mostly in
  formant scale, which the warp imitates.
* Validation on a held-out sample of training-speaker clips (disjoint from
  the training clips), at -10 dB for noisy training, beam-decoded.
* ``qat=True`` fine-tunes a float checkpoint (``init``) with the hybrid
  8/4/4 + 4/4/4 scheme: activation ranges calibrated on training batches,
  then fake quantization (:func:`navir_avsr.model.nn.quant.prepare_qat`).
* ``finetune=MODEL`` continues from a whole model file, float or QAT (a
  shipped model is QAT): its weights, feature config and quantization are
  kept, so a QAT model goes on training with the activation ranges it was
  calibrated with (adapting to new speakers, :mod:`navir_avsr.training.finetune`).
* Any :class:`navir_avsr.data.corpora.ClipCorpus` can be trained on (``corpus``:
  a folder corpus or ``grid:ROOT``; default the synthetic corpus); the model
  emits that corpus's grammar's vocabulary and records the grammar.

Everything is resumable: a checkpoint (atomic write) after every epoch and
every ``save_every`` steps holds the model, optimizer and step; the clip order
and all randomness derive from ``(seed, epoch, step)``, so a resumed run
continues the same sequence.  A JSONL log gets one line per ``log_every``
steps and per validation.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from navir_avsr.model.nn.navir import model_inputs, model_streams
from navir_avsr.model.nn.quant import RANGE_FLOOR, ActivityMeter, range_parameters, threshold_parameters

from .augment import TRAIN_SNRS, NoiseBank, RoomBank, augment_clip, augment_features

__all__ = ["TrainConfig", "Trainer", "train", "ctc_batch_loss", "fusion_ctc_loss", "load_heads", "model_config",
           "sparsity_weight", "distill_loss"]


@dataclass
class TrainConfig:
    """What one training run does (all of it is written to the checkpoint and the card).

    Attributes:
        modality: ``audio``, ``video`` or ``av``.
        noise_train: ``clean`` or ``noisy`` (machinery augmentation).
        qat: quantization-aware fine-tuning of ``init`` (a float checkpoint).
        out: run folder (checkpoints ``last.pt``, ``best.pt``, log ``log.jsonl``).
        epochs: passes over the training clips (``epoch_clips`` caps one pass).
        epoch_clips: clips per epoch (0: all); smaller epochs mean more checkpoints.
        batch: clips per step.
        lr, weight_decay, warmup: optimizer.
        val_count: held-out training-speaker clips used for validation.
        max_clips: use at most this many training clips (0: all), for smoke runs.
        seed: order and augmentation randomness.
        corpus_seed, train_speakers, unseen_speakers, voices, train_sentences: the corpus
            (:class:`navir_avsr.data.corpus.CorpusSpec`).
        noise: noise spec for augmentation and validation (class, ``machinery`` or path).
        aug_ratio, snrs_db, flip_p, jitter_p: augmentation (the paper's).
        geom_p: probability of the lip-appearance augmentation (not in the paper; 0 disables).
        spec_p: probability of the spectrogram augmentation (warp and masks; not in the paper; 0 disables).
        room_p, mic_p, tempo_p, video_fault_p: probabilities of room reverberation,
            a random microphone, a tempo change and (audio-visual models) a
            camera fault (:mod:`navir_avsr.training.augment`; 0 disables each).
        codec_p: probability of a lossy channel (AAC / MP3 / Opus at a low bit-rate, half the time
            after a telephone band; :func:`navir_avsr.training.augment.codec_channel`).
        video_loss_p, audio_fault_p: ``av`` only: probabilities that the lips are lost
            (grey, black, noise, occluded, no face) or the microphone fails (dead, clipped,
            drowned at -20 dB); at most one of them per clip.
        room_bank: impulse responses precomputed for ``room_p``.
        spec_norm: the log-mel normalisation of a new model (``clip``, ``band`` or ``sliding``,
            :data:`navir_avsr.model.features.SPEC_NORMS`); QAT and resumed runs keep
            their checkpoint's.
        frame_norm: the lip-frame normalisation of a new model (``clip`` or ``sliding``,
            :data:`navir_avsr.model.features.FRAME_NORMS`); with ``spec_norm="sliding"``
            the model's features stream (:attr:`navir_avsr.model.features.FeatureConfig.streams`).
        warp: the vocal-tract warp factor of ``spec_p`` lies in 1 -+ ``warp``.
        spec_lifter: cepstral coefficients a new model's log-mel keeps (0: all;
            :class:`navir_avsr.model.features.FeatureConfig`).
        val_snr_db: SNR of the validation clips for noisy training (None: clean).
        save_every: steps between mid-epoch checkpoints (0: epoch ends only).
        threads: torch threads.
        model_kwargs: overrides for :class:`NavirAVSR` (alphas, dims).
        init_encoders: float checkpoints whose encoders (image, temporal video,
            spectrogram; whichever they have and this model shares) start this
            float run, e.g. an ``av`` model from trained ``video`` and ``audio``
            models; the head always starts fresh.
        corpus: ``--corpus`` spec of the training corpus (:func:`navir_avsr.data.named.open_corpus`:
            a folder corpus or ``grid:ROOT``); None: the synthetic corpus of the fields above.
        protocol: the split protocol whose ``train`` split is trained on (``unseen`` or ``overlapped``).
        finetune: a model file (shipped name or path, float or QAT) this run continues from,
            keeping its quantization and features (``modality`` must be its modality).
        range_lr: quantized runs only: learning rate of the ReLU blocks' activation
            ranges, which then train with the weights (LSQ-style gradient through the
            quantizer; same warm-up and decay as ``lr``, no weight decay, its own
            gradient clipping).  0: the ranges stay as calibrated.
        sparsity: quantized runs only: weight of the sparsity penalty added to the CTC
            loss, ``sparsity * firing rate`` of the batch's quantized activations, with a
            straight-through gradient at the firing threshold
            (:class:`navir_avsr.model.nn.quant.ActivityMeter`); a lower firing rate is a
            lower energy on the chip.  0: no penalty.
        sparsity_ramp: steps over which the penalty's weight rises linearly from 0 to ``sparsity``
            (:func:`sparsity_weight`; 0: at full weight from the first step), so the thresholds move
            once the quantized model has settled, not against its first gradients.
        distill_from: a model file (a shipped name or a path) whose per-window posteriors this run also
            learns from: its loss adds ``distill_weight x distill_temp**2 x KL(teacher || student)`` of
            both sides' log-probabilities at temperature ``distill_temp``, per window, on the same
            augmented batch (:func:`distill_loss`). The teacher must read the same features and no
            stream the student lacks; a wide float model free of the chip's constraints, typically.
        chatter_p: the share of training clips that are chatter (:mod:`navir_avsr.lang.chatter`,
            ``train`` split, spoken by the training voices), their words outside the grammar's
            vocabulary the filler token (:data:`navir_avsr.model.decode.FILLER`), so the model learns
            to say that what it hears is not a command. The model emits the filler (a model started
            from one without it grows it, :func:`navir_avsr.model.modelio.with_filler`; float only).
            Synthetic corpora only. 0: no chatter.
        threshold_lr: quantized runs only: learning rate of the biases of the blocks with an
            activation (BN shifts, folded into the chip's thresholds), in their own group
            without weight decay; moving a threshold is what silences an activation, and at
            the weights' rate it moves too slowly for a sparsity run.  0: they learn with
            the weights at ``lr``.
    """

    modality: str = "av"
    noise_train: str = "noisy"
    qat: bool = False
    init: str | None = None
    out: str = "runs/av"
    epochs: int = 4
    epoch_clips: int = 0
    batch: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 100
    val_count: int = 96
    max_clips: int = 0
    seed: int = 0
    corpus_seed: int = 0
    train_speakers: int = 20
    unseen_speakers: int = 8
    voices: str = "espeak"
    train_sentences: int = 0
    noise: str = "machinery"
    aug_ratio: float = 0.8
    snrs_db: tuple[float, ...] = TRAIN_SNRS
    flip_p: float = 0.5
    jitter_p: float = 0.05
    geom_p: float = 0.0
    spec_p: float = 0.0
    room_p: float = 0.0
    mic_p: float = 0.0
    tempo_p: float = 0.0
    video_fault_p: float = 0.0
    video_loss_p: float = 0.0
    audio_fault_p: float = 0.0
    codec_p: float = 0.0
    room_bank: int = 96
    spec_norm: str = "clip"
    frame_norm: str = "clip"
    spec_lifter: int = 0
    warp: float = 0.12
    val_snr_db: float | None = -10.0
    noise_bank: int = 256
    save_every: int = 200
    log_every: int = 10
    threads: int = 2
    model_kwargs: dict = field(default_factory=dict)
    init_encoders: tuple[str, ...] = ()
    corpus: str | None = None
    protocol: str = "unseen"
    finetune: str | None = None
    range_lr: float = 0.0
    sparsity: float = 0.0
    sparsity_ramp: int = 0
    distill_from: str | None = None
    distill_weight: float = 0.0
    distill_temp: float = 2.0
    threshold_lr: float = 0.0
    chatter_p: float = 0.0

    def __post_init__(self) -> None:
        if self.modality not in ("audio", "video", "av"):
            raise ValueError(f"modality must be audio, video or av, got {self.modality!r}")
        if self.noise_train not in ("clean", "noisy"):
            raise ValueError(f"noise_train must be clean or noisy, got {self.noise_train!r}")
        if self.qat and not self.init:
            raise ValueError("QAT fine-tunes a float model: give init=<float checkpoint>")
        if self.range_lr < 0:
            raise ValueError(f"range_lr must be >= 0, got {self.range_lr}")
        if not (self.sparsity >= 0 and math.isfinite(self.sparsity)):
            raise ValueError(f"sparsity must be a finite number >= 0, got {self.sparsity}")
        if not (self.threshold_lr >= 0 and math.isfinite(self.threshold_lr)):
            raise ValueError(f"threshold_lr must be a finite number >= 0, got {self.threshold_lr}")
        if self.distill_weight < 0 or not math.isfinite(self.distill_weight) or not self.distill_temp > 0:
            raise ValueError("distill_weight must be >= 0 and distill_temp > 0")
        if bool(self.distill_from) != bool(self.distill_weight):
            raise ValueError("distillation needs both distill_from (the teacher) and distill_weight > 0")
        if self.sparsity_ramp < 0:
            raise ValueError(f"sparsity_ramp is a number of steps >= 0, got {self.sparsity_ramp}")
        if self.batch < 1 or self.epochs < 1:
            raise ValueError("batch and epochs must be at least 1")
        for name in ("geom_p", "spec_p", "aug_ratio", "flip_p", "jitter_p", "room_p", "mic_p", "tempo_p",
                     "video_fault_p", "video_loss_p", "audio_fault_p", "codec_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} is a probability, got {getattr(self, name)}")
        if not 0.0 <= self.chatter_p <= 0.5:
            raise ValueError(f"chatter_p is the share of chatter among the training clips, at most 0.5; "
                             f"got {self.chatter_p}")
        if self.chatter_p and self.corpus:
            raise ValueError("chatter_p adds chatter spoken by the synthetic corpus's voices; it does not go "
                             "with a corpus folder or GRID")
        if self.video_loss_p + self.audio_fault_p > 1.0:
            raise ValueError("video_loss_p + audio_fault_p is the chance that one stream is lost: at most 1")
        if (self.video_loss_p or self.audio_fault_p) and self.modality != "av":
            raise ValueError("video_loss_p and audio_fault_p train an av model to weigh its streams")
        self.snrs_db = tuple(float(s) for s in self.snrs_db)
        self.init_encoders = tuple(str(p) for p in self.init_encoders)
        if self.qat and self.init_encoders:
            raise ValueError("init_encoders starts a float run; QAT starts from one whole float checkpoint (init)")
        if self.finetune and (self.qat or self.init_encoders):
            raise ValueError("finetune continues one whole model file as it is (float or QAT); "
                             "it takes neither qat nor init_encoders")
        from navir_avsr.data.corpus import PROTOCOLS

        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, got {self.protocol!r}")


# --- data ----------------------------------------------------------------------

def _features(model_modality: str, audio: np.ndarray, sample_rate: int, frames: np.ndarray, fcfg):
    from navir_avsr.model.features import extract

    use_a = model_modality in ("audio", "av")
    use_v = model_modality in ("video", "av")
    return extract(audio if use_a else None, sample_rate, frames if (use_v or not use_a) else None, fcfg)


def ctc_batch_loss(logits: torch.Tensor, counts: Sequence[int], targets: Sequence[Sequence[int]]) -> torch.Tensor:
    """Mean CTC loss (per target token, as torch's ``reduction='mean'``) of flat (sum windows, V) logits."""
    T = max(counts)
    B = len(counts)
    logp = F.log_softmax(logits, dim=-1)
    padded = logp.new_zeros((T, B, logits.shape[1]))
    o = 0
    for b, n in enumerate(counts):
        padded[:n, b] = logp[o:o + n]
        o += n
    flat = torch.tensor([t for seq in targets for t in seq], dtype=torch.long)
    return F.ctc_loss(padded, flat, torch.tensor(list(counts)), torch.tensor([len(t) for t in targets]),
                      blank=0, reduction="mean", zero_infinity=True)


def model_config(model, fcfg, quant: str | None, grammar=None) -> dict:
    """The JSON config stored in every checkpoint and model file (``grammar``: the language the model
    emits, NAVIR by default, recorded by its :data:`navir_avsr.lang.grammar.GRAMMARS` key)."""
    from navir_avsr.lang.grammar import NAVIR, grammar_key

    return {"model": dict(model.config), "features": fcfg.to_dict(), "quant": quant,
            "grammar": grammar_key(grammar or NAVIR)}


ENCODERS = ("image_encoder", "video_encoder", "spec_encoder")


def fusion_ctc_loss(out: torch.Tensor, counts: Sequence[int], targets: Sequence[Sequence[int]],
                    vocab_size: int, heads_weight: float = 1.0) -> torch.Tensor:
    """A fusion head's loss: CTC of the gate's mixture plus ``heads_weight`` x the mean CTC of its three heads.

    The heads' own losses keep the audio-only and video-only heads competent by themselves, so the
    gate has a good head to lean on when the other stream fails (:class:`navir_avsr.model.nn.FusionHead`).
    """
    from navir_avsr.model.nn.navir import fuse

    V = vocab_size
    mixture = ctc_batch_loss(fuse(out, V), counts, targets)
    own = sum(ctc_batch_loss(out[:, i * V:(i + 1) * V], counts, targets) for i in range(3)) / 3
    return mixture + heads_weight * own


def load_heads(model, path: str) -> list[str]:
    """A fusion model's audio-only or video-only head from a float ``audio`` / ``video`` checkpoint's head.

    Returns the heads copied (``audio``, ``video``, or none: ``model`` has no fusion head, the
    checkpoint is not a single-stream model, or its head is of another size).
    """
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.model.nn.navir import FUSION_HEADS

    if not getattr(model, "fused", False):
        return []
    blob = load_model_file(path)
    kind = blob["config"]["model"].get("modality")
    if kind not in ("audio", "video"):
        return []
    src = blob["state_dict"]
    first, second = model.head.layers[0].fc, model.head.layers[1].fc
    H, V = model.head.hidden, model.vocab_size
    # A head without the filler starts a fusion head with it: its words are copied, the filler's row stays new.
    Vs = V - 1 if model.config.get("filler") and not blob["config"]["model"].get("filler") else V
    if "head.layers.2.fc.weight" in src or tuple(src["head.layers.0.fc.weight"].shape)[0] != H \
            or tuple(src["head.layers.1.fc.weight"].shape) != (Vs, H):
        return []  # another head layout: the fusion head's block starts fresh
    i = FUSION_HEADS.index(kind)
    dv = model.video_encoder.dim
    cols = slice(dv, None) if kind == "audio" else slice(0, dv)
    with torch.no_grad():
        first.weight[i * H:(i + 1) * H, cols] = src["head.layers.0.fc.weight"]
        first.bias[i * H:(i + 1) * H] = src["head.layers.0.fc.bias"]
        second.weight[i * V:i * V + Vs, i * H:(i + 1) * H] = src["head.layers.1.fc.weight"]
        second.bias[i * V:i * V + Vs] = src["head.layers.1.fc.bias"]
    return [kind]


def load_encoders(model, path: str) -> list[str]:
    """Copy the encoders a float checkpoint shares with ``model`` into it; returns the parts copied.

    Raises:
        ValueError: a quantized checkpoint, or one that shares no encoder with ``model``.
    """
    from navir_avsr.model.modelio import load_model_file

    blob = load_model_file(path)
    if blob["config"].get("quant"):
        raise ValueError(f"{path} is quantized; encoders are taken from float checkpoints")
    src = blob["state_dict"]
    own = model.state_dict()
    parts = []
    for part in ENCODERS:
        keys = [k for k in own if k.startswith(part + ".")]
        if not keys or not all(k in src for k in keys):
            continue
        bad = [k for k in keys if src[k].shape != own[k].shape]
        if bad:
            # Silently skipping would start this part from scratch under a name that says otherwise.
            raise ValueError(f"{path}: {part} has other shapes than this model's ({bad[0]}: "
                             f"{tuple(src[bad[0]].shape)} vs {tuple(own[bad[0]].shape)}); build the model "
                             f"with the same widths (alpha) as that checkpoint")
        for k in keys:
            own[k].copy_(src[k].to(own[k].dtype))
        parts.append(part)
    if not parts:
        raise ValueError(f"{path} shares no encoder with this {model.modality!r} model")
    return parts


def _check_grammar(blob: dict, grammar, source) -> None:
    """A model file that starts a run must emit the corpus's language."""
    from navir_avsr.lang.grammar import grammar_key

    have, want = blob["config"].get("grammar", "navir"), grammar_key(grammar)
    if have != want:
        raise ValueError(f"{source} decodes the {have!r} grammar; this corpus speaks {want!r}")


def distill_loss(student_logp: torch.Tensor, teacher_logp: torch.Tensor, temp: float) -> torch.Tensor:
    """``temp**2 x`` the mean over windows of KL(teacher || student), both (N, V) log-probabilities softened
    by ``temp`` (Hinton et al.'s scaling, so the gradient's size does not depend on the temperature)."""
    s = F.log_softmax(student_logp / temp, dim=-1)
    t = F.log_softmax(teacher_logp / temp, dim=-1)
    return temp * temp * (t.exp() * (t - s)).sum(dim=-1).mean()


def sparsity_weight(step: int, cfg: TrainConfig) -> float:
    """The sparsity penalty's weight at ``step``: ``cfg.sparsity``, ramped up over ``cfg.sparsity_ramp`` steps."""
    if cfg.sparsity_ramp <= 0:
        return cfg.sparsity
    return cfg.sparsity * min(1.0, step / cfg.sparsity_ramp)


def _lr_scale(step: int, total: int, cfg: TrainConfig) -> float:
    """The schedule's factor at ``step``: linear warm-up, then cosine decay to 2 %; each group's base rate times it."""
    if step < cfg.warmup:
        return (step + 1) / cfg.warmup
    p = min(1.0, (step - cfg.warmup) / max(1, total - cfg.warmup))
    return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * p))


# --- trainer -------------------------------------------------------------------------

class Trainer:
    """One run: data split, model, optimizer, loop, checkpoints, log (see the module docstring)."""

    def __init__(self, cfg: TrainConfig, *, corpus=None, progress: bool = True, resume: bool = False):
        from navir_avsr.data.corpus import Corpus, CorpusSpec, chatter_corpus
        from navir_avsr.model.decode import BeamDecoder, Vocab
        from navir_avsr.model.features import FeatureConfig
        from navir_avsr.model.modelio import load_model_file
        from navir_avsr.model.nn.navir import NavirAVSR

        self.cfg = cfg
        self.progress = progress
        torch.set_num_threads(cfg.threads)
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.log_path = self.out / "log.jsonl"
        if corpus is None and cfg.corpus:
            from navir_avsr.data.named import open_corpus

            corpus = open_corpus(cfg.corpus, needs_video=cfg.modality != "audio")
        self.corpus = corpus or Corpus(CorpusSpec(seed=cfg.corpus_seed, train_speakers=cfg.train_speakers,
                                                  unseen_speakers=cfg.unseen_speakers, voices=cfg.voices,
                                                  train_sentences=cfg.train_sentences))
        self.fcfg = FeatureConfig(spec_norm=cfg.spec_norm, spec_lifter=cfg.spec_lifter, frame_norm=cfg.frame_norm)
        items = self.corpus.items("train", cfg.protocol)
        if not items:
            raise ValueError(f"the corpus's {cfg.protocol}/train split is empty: nothing to train on")
        order = np.random.default_rng([cfg.corpus_seed, 0x5A1]).permutation(len(items))
        n_val = min(cfg.val_count, max(0, len(items) - 1))
        self.val_items = [items[i] for i in order[:n_val]]
        self.train_items = [items[i] for i in order[n_val:]]
        if cfg.max_clips:
            self.train_items = self.train_items[:cfg.max_clips]
        self.chatter, self._chatter_ids = None, frozenset()
        if cfg.chatter_p:
            if not isinstance(self.corpus, Corpus):
                raise ValueError("chatter_p adds chatter spoken by the synthetic corpus's voices; this corpus "
                                 "has none")
            self.chatter = chatter_corpus(self.corpus.spec, cfg.chatter_p, self.corpus.cache_dir)
            extra = self.chatter.items("train", "unseen")
            n = int(round(len(self.train_items) * cfg.chatter_p / (1 - cfg.chatter_p)))
            pick = np.random.default_rng([cfg.corpus_seed, 0xC4A7]).permutation(len(extra))[:n]
            chat = [extra[i] for i in sorted(pick)]
            self._chatter_ids = frozenset(it.clip_id for it in chat)
            self.train_items = self.train_items + chat
        self.bank = (NoiseBank(cfg.noise, "train", cfg.noise_bank, seed=cfg.seed)
                     if cfg.noise_train == "noisy" and cfg.modality != "video" else None)
        self.rooms = (RoomBank(cfg.room_bank, seed=cfg.seed)
                      if cfg.room_p > 0 and cfg.modality != "video" else None)
        self.quant = "hybrid" if cfg.qat else None
        self.step = 0
        self.epoch = 0
        self.best = math.inf
        resumed = None
        last = self.out / "last.pt"
        if resume and last.is_file():
            resumed = load_model_file(last)
            if resumed["extra"].get("train_config", {}).get("modality") != cfg.modality:
                raise ValueError(f"{last} was trained for another modality; not resuming from it")
            built = resumed["config"]["model"]
            for key, asked in cfg.model_kwargs.items():
                had = built.get(key, False if key == "fusion" else None)
                if (list(had) if isinstance(had, (list, tuple)) else had) != \
                        (list(asked) if isinstance(asked, (list, tuple)) else asked):
                    # Resuming would quietly go on with the checkpoint's model, not the one asked for.
                    raise ValueError(f"{last} was built with {key}={had!r}; this run asks {key}={asked!r}: resume "
                                     f"with the same setting, or train into another --out")
            self._start_from(resumed, last, grow_filler=False)
            self.quant = resumed["config"].get("quant")
        elif cfg.qat:
            init = load_model_file(cfg.init)
            if init["config"].get("quant"):
                raise ValueError(f"{cfg.init} is already quantized; QAT starts from a float checkpoint")
            self._start_from(init, cfg.init)
            from navir_avsr.model.nn.quant import prepare_qat

            # Calibrate on augmented training batches: the ranges must cover noisy inputs too.
            rng = np.random.default_rng([cfg.seed, 0xCA1])
            calib = [self._batch(self.train_items[i:i + cfg.batch], rng)[0] for i in
                     range(0, min(len(self.train_items), 8 * cfg.batch), cfg.batch)]
            prepare_qat(self.model, calib, self.quant)
        elif cfg.finetune:
            from navir_avsr.model.recognizer import model_path

            start = load_model_file(model_path(cfg.finetune))
            if start["config"]["model"].get("modality") != cfg.modality:
                raise ValueError(f"{cfg.finetune} is a {start['config']['model'].get('modality')!r} model; "
                                 f"fine-tuning keeps its modality (set modality to match)")
            self._start_from(start, cfg.finetune)
            self.quant = start["config"].get("quant")
        else:
            self.vocab = Vocab(self.corpus.grammar, filler=cfg.chatter_p > 0)
            self.model = NavirAVSR(len(self.vocab), cfg.modality, **cfg.model_kwargs,
                                   **({"filler": True} if self.vocab.filler else {}))
            for path in cfg.init_encoders:
                self._log(event="init_encoders", path=path,
                          parts=load_encoders(self.model, path) + [f"{h} head" for h in load_heads(self.model, path)])
        if (cfg.sparsity or cfg.threshold_lr) and not self.quant:
            raise ValueError("sparsity and threshold_lr act on quantized activations: use them with qat, a finetune "
                             "of a QAT model, or a resumed quantized run")
        self.decoder = BeamDecoder(self.corpus.grammar, beam=8, filler=self.vocab.filler)
        if cfg.chatter_p and not self.vocab.filler:
            raise ValueError(f"{self.out / 'last.pt'} has no filler token; a run with chatter_p trains one: "
                             f"train into another --out")
        self.model.train()
        self._load_teacher()
        self.opt = self._optimizer()
        if resumed is not None:
            ex = resumed["extra"]
            try:
                self.opt.load_state_dict(ex["optimizer"])
            except ValueError as exc:  # e.g. range_lr switched on or off between the runs
                raise ValueError(f"{last}: its optimizer does not match this run's ({exc}); "
                                 f"resume with the settings it was started with") from None
            bases = {"weights": cfg.lr, "ranges": cfg.range_lr, "thresholds": cfg.threshold_lr}
            for g, name in zip(self.opt.param_groups, ("weights", "ranges", "thresholds")):
                # Checkpoints from before range_lr have no base_lr, and from before threshold_lr no names.
                g["base_lr"] = bases[g.get("name", name)]
            self.step, self.epoch, self.best = int(ex["step"]), int(ex["epoch"]), float(ex.get("best", math.inf))
        self.per_epoch = math.ceil(self.epoch_size / cfg.batch)
        self.total_steps = self.per_epoch * cfg.epochs

    def _optimizer(self) -> torch.optim.Optimizer:
        """AdamW over the weights; in a quantized run a second group may learn the ranges (``range_lr``)
        and a third the thresholds (``threshold_lr``)."""
        cfg = self.cfg
        ranges = range_parameters(self.model) if self.quant and cfg.range_lr > 0 else []
        for p in ranges:
            p.requires_grad_(True)
        thresholds = threshold_parameters(self.model) if self.quant and cfg.threshold_lr > 0 else []
        apart = {id(p) for p in ranges + thresholds}
        weights = [p for p in self.model.parameters() if p.requires_grad and id(p) not in apart]
        self.ranges = ranges
        groups = [{"params": weights, "base_lr": cfg.lr, "name": "weights"}]
        if ranges:
            groups.append({"params": ranges, "base_lr": cfg.range_lr, "weight_decay": 0.0, "name": "ranges"})
        if thresholds:
            groups.append({"params": thresholds, "base_lr": cfg.threshold_lr, "weight_decay": 0.0,
                           "name": "thresholds"})
        # Clipped together, as before thresholds had their own rate; the ranges apart (see steps()).
        self.clipped = weights + thresholds
        return torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)

    def _start_from(self, blob: dict, source, grow_filler: bool = True) -> None:
        """The model of a loaded model file, with the features it was trained on; it must speak the corpus's grammar.

        ``grow_filler``: a run with chatter gives a model without the filler token one (not a resumed run's).
        """
        from navir_avsr.model.decode import Vocab
        from navir_avsr.model.features import FeatureConfig
        from navir_avsr.model.modelio import ModelFileError, build_model, with_filler

        _check_grammar(blob, self.corpus.grammar, source)
        if grow_filler and self.cfg.chatter_p and not blob["config"]["model"].get("filler"):
            try:
                blob = with_filler(blob, seed=self.cfg.seed)
            except ModelFileError as exc:
                raise ValueError(f"{source}: {exc}") from None
            self._log(event="filler_added", source=str(source))
        self.model = build_model(blob, source=str(source))
        # The vocabulary is the model's: with the filler if it emits one (trained on chatter before or now).
        self.vocab = Vocab(self.corpus.grammar, filler=bool(self.model.config.get("filler")))
        self.fcfg = FeatureConfig(**blob["config"]["features"])

    @property
    def epoch_size(self) -> int:
        n = len(self.train_items)
        return min(n, self.cfg.epoch_clips) if self.cfg.epoch_clips else n

    # -- data ------------------------------------------------------------------------
    def _batch(self, items, rng: np.random.Generator):
        feats, targets = [], []
        for it in items:
            clip = (self.chatter if it.clip_id in self._chatter_ids else self.corpus).load(it)
            audio, frames, _ = augment_clip(clip.audio, clip.frames, self.cfg, rng, self.bank, self.rooms,
                                            clip.sample_rate)
            f = _features(self.cfg.modality, audio, clip.sample_rate, frames, self.fcfg)
            feats.append(augment_features(f, self.cfg, rng, self.fcfg))
            targets.append(self.vocab.encode(it.sentence))
        x, counts = model_inputs(self.model, feats)
        return x, counts, targets

    def _epoch_order(self, epoch: int) -> np.ndarray:
        # Epochs with epoch_clips < all walk on through one long permutation stream.
        rng = np.random.default_rng([self.cfg.seed, epoch, 0xE0])
        return rng.permutation(len(self.train_items))[: self.epoch_size]

    # -- checkpoints and log --------------------------------------------------------
    def _log(self, **row) -> None:
        row = {"time": round(time.time(), 1), **row}
        with open(self.log_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def save(self, name: str = "last.pt") -> Path:
        from navir_avsr.model.modelio import save_model_file

        extra = {"optimizer": self.opt.state_dict(), "step": self.step, "epoch": self.epoch, "best": self.best,
                 "train_config": json.loads(json.dumps(asdict(self.cfg)))}
        return save_model_file(self.out / name, self.model,
                               model_config(self.model, self.fcfg, self.quant, self.corpus.grammar), extra=extra)

    # -- validation -----------------------------------------------------------------
    @torch.no_grad()
    def validate(self) -> dict:
        """Loss, WER and command accuracy on the held-out training-speaker clips (beam search)."""
        import jiwer

        from navir_avsr.lang.grammar import same_command
        from navir_avsr.speech.noise import mix

        if not self.val_items:
            return {}
        was = self.model.training
        self.model.eval()
        rng = np.random.default_rng([self.cfg.corpus_seed, 0x7A1])
        snr = self.cfg.val_snr_db if (self.bank is not None) else None
        losses, refs, hyps, correct = [], [], [], 0
        try:
            for i in range(0, len(self.val_items), self.cfg.batch):
                chunk = self.val_items[i:i + self.cfg.batch]
                feats, targets = [], []
                for it in chunk:
                    clip = self.corpus.load(it)
                    audio = clip.audio if snr is None else mix(clip.audio, self.bank.segment(clip.audio.size, rng), snr)
                    feats.append(_features(self.cfg.modality, audio, clip.sample_rate, clip.frames, self.fcfg))
                    targets.append(self.vocab.encode(it.sentence))
                x, counts = model_inputs(self.model, feats)
                out = self.model(**x)
                losses.append(float(self._loss(out, counts, targets)) * len(chunk))
                logits = self.model.log_probs(out) if self.model.fused else out
                o = 0
                for it, n in zip(chunk, counts):
                    d = self.decoder(logits[o:o + n].numpy())
                    o += n
                    refs.append(it.sentence)
                    hyps.append(d.sentence)
                    correct += int(same_command(self.corpus.grammar, d.sentence, it.sentence))
        finally:
            self.model.train(was)
        return {"val_loss": sum(losses) / len(self.val_items), "val_wer": float(jiwer.wer(refs, hyps)),
                "val_command_accuracy": correct / len(self.val_items), "val_snr_db": snr, "val_n": len(refs)}

    def _loss(self, out: torch.Tensor, counts: Sequence[int], targets: Sequence[Sequence[int]],
              x: dict | None = None) -> torch.Tensor:
        """The CTC loss of the model's output (a fusion head's, :func:`fusion_ctc_loss`), plus distillation
        from the teacher on the same inputs ``x`` when the run has one."""
        if self.model.fused:
            loss = fusion_ctc_loss(out, counts, targets, self.model.vocab_size)
        else:
            loss = ctc_batch_loss(out, counts, targets)
        if self.teacher is not None and x is not None:
            with torch.no_grad():
                t = self.teacher(**model_streams(self.teacher, x))
                t = self.teacher.log_probs(t)
            loss = loss + self.cfg.distill_weight * distill_loss(self.model.log_probs(out), t, self.cfg.distill_temp)
        return loss

    def _load_teacher(self) -> None:
        """The run's teacher (``distill_from``), checked against the student; None without distillation."""
        from navir_avsr.model.modelio import build_model, load_model_file
        from navir_avsr.model.recognizer import model_path

        self.teacher = None
        if not self.cfg.distill_from:
            return
        path = model_path(self.cfg.distill_from)
        blob = load_model_file(path)
        _check_grammar(blob, self.corpus.grammar, path)
        from navir_avsr.model.features import FeatureConfig

        features = FeatureConfig(**(blob["config"].get("features") or {}))
        if features != self.fcfg:
            raise ValueError(f"{path}: the teacher reads other features than this run ({features.to_dict()} against "
                             f"{self.fcfg.to_dict()}); distillation compares the same windows")
        teacher = build_model(blob, source=str(path)).eval()
        missing = [s for s, needs in (("video", teacher.uses_video), ("audio", teacher.uses_audio))
                   if needs and not getattr(self.model, f"uses_{s}")]
        if missing:
            raise ValueError(f"{path}: the teacher reads {missing[0]}, which this {self.cfg.modality!r} student "
                             f"does not")
        for p in teacher.parameters():
            p.requires_grad_(False)
        self.teacher = teacher
        self._log(event="teacher", path=str(path), modality=teacher.modality)

    # -- loop -------------------------------------------------------------------------
    def steps(self) -> Iterator[float]:
        """Run to the end, yielding each step's loss (for tests and progress)."""
        from tqdm.auto import tqdm

        cfg = self.cfg
        bar = tqdm(total=self.total_steps, initial=self.step, desc=f"train {cfg.modality}{' qat' if cfg.qat else ''}",
                   unit="step", disable=not self.progress)
        t_last, n_last, losses = time.perf_counter(), 0, []
        rates = []
        meter = ActivityMeter(self.model) if cfg.sparsity else None
        t0 = time.perf_counter()
        try:
            while self.step < self.total_steps:
                epoch = self.step // self.per_epoch
                self.epoch = epoch
                pos = self.step - epoch * self.per_epoch
                order = self._epoch_order(epoch)
                idx = order[pos * cfg.batch:(pos + 1) * cfg.batch]
                rng = np.random.default_rng([cfg.seed, self.step, 0xB47])
                x, counts, targets = self._batch([self.train_items[i] for i in idx], rng)
                scale = _lr_scale(self.step, self.total_steps, cfg)
                for g in self.opt.param_groups:
                    g["lr"] = g["base_lr"] * scale
                if meter is None:
                    loss = self._loss(self.model(**x), counts, targets, x)
                else:
                    meter.reset()
                    with meter:
                        logits = self.model(**x)
                    penalty = meter.penalty()
                    loss = self._loss(logits, counts, targets, x) + sparsity_weight(self.step, cfg) * penalty
                    rates.append(meter.rate())
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                # Apart: a range's gradient sums over every activation of its layer and
                # would otherwise take over the weights' clipping norm.
                torch.nn.utils.clip_grad_norm_(self.clipped, 5.0)
                if self.ranges:
                    torch.nn.utils.clip_grad_norm_(self.ranges, 5.0)
                self.opt.step()
                if self.ranges:
                    with torch.no_grad():
                        for p in self.ranges:
                            p.clamp_(min=RANGE_FLOOR)
                self.step += 1
                lv = loss.detach().item()
                losses.append(lv)
                n_last += len(idx)
                bar.update()
                bar.set_postfix(loss=f"{lv:.3f}")
                if self.step % cfg.log_every == 0:
                    dt = time.perf_counter() - t_last
                    extra = {"firing_rate": float(np.mean(rates))} if rates else {}
                    self._log(step=self.step, epoch=epoch, loss=float(np.mean(losses)),
                              lr=self.opt.param_groups[0]["lr"], clips_per_s=round(n_last / max(dt, 1e-9), 3),
                              elapsed_s=round(time.perf_counter() - t0, 1), **extra)
                    t_last, n_last, losses = time.perf_counter(), 0, []
                    rates = []
                epoch_end = self.step % self.per_epoch == 0
                if epoch_end:
                    self.epoch = epoch + 1
                    val = self.validate()
                    self._log(step=self.step, epoch=epoch + 1, **val)
                    if val and val["val_loss"] < self.best:
                        self.best = val["val_loss"]
                        self.save("best.pt")
                    self.save()
                elif cfg.save_every and self.step % cfg.save_every == 0:
                    self.save()
                yield lv
        finally:
            bar.close()

    def run(self) -> dict:
        """Train to the end; returns the last validation figures and the wall time."""
        t0 = time.perf_counter()
        self._log(event="start", step=self.step, config=json.loads(json.dumps(asdict(self.cfg))),
                  train_clips=len(self.train_items), val_clips=len(self.val_items), total_steps=self.total_steps)
        for _ in self.steps():
            pass
        wall = time.perf_counter() - t0
        self._log(event="done", step=self.step, wall_s=round(wall, 1))
        return {"steps": self.step, "wall_s": wall, "out": str(self.out)}


def train(cfg: TrainConfig, *, resume: bool = False, progress: bool = True, corpus=None) -> dict:
    """Run :class:`Trainer` for ``cfg`` (resuming from ``cfg.out/last.pt`` if asked and present)."""
    return Trainer(cfg, corpus=corpus, progress=progress, resume=resume).run()
