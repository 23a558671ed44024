"""Load a trained NAVIR recognizer and turn a spoken command (audio, lip frames) into a sentence.

    >>> from navir_avsr import Recognizer
    >>> rec = Recognizer.load("av")                    # shipped: av, audio, video; or a path to a .pt
    >>> r = rec.recognize(audio, 16000, frames)        # either stream may be absent if the model allows
    >>> r.sentence, r.command, r.score, r.fallback

Loading is safe: the ``.pt`` is read with ``torch.load(weights_only=True)``
(no pickled code runs) and must carry the navir tag (:mod:`navir_avsr.model.modelio`).

Bad input never yields a wrong answer presented as a right one: wrong sample
rates are resampled and wrongly sized frames resized (documented conversions);
empty, silent, NaN or infinite input, a missing stream the model needs,
audio and video of different lengths, and input longer than
:data:`MAX_RECOGNIZE_SECONDS` (a recording, not a command) raise
:class:`RecognitionError`.  The
decoder always returns a grammatical sentence, so a :class:`Recognition`
also says how it was reached: ``fallback`` is not None when no beam
hypothesis completed a sentence (the sentence was guessed by completing or
shortening a prefix), and ``greedy`` is the unconstrained CTC reading;
``reliable`` is False in either case of doubt.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navir_avsr.errors import NavirError
from navir_avsr.lang.grammar import NAVIR, Command, Grammar
from navir_avsr.media.spec import FPS, MAX_CLIP_SECONDS, SAMPLE_RATE

from .modelio import ModelFileError
from .shipped import BACKENDS, ONEDNN_PRIMITIVE_CACHE_CAPACITY, SHIPPED, models_dir, shipped_models

__all__ = ["Recognizer", "Recognition", "RecognitionError", "ModelFileError", "SHIPPED", "models_dir", "model_path",
           "MAX_RECOGNIZE_SECONDS", "BACKENDS"]

#: Longest input :meth:`Recognizer.recognize` decodes, in seconds (each stream; four times the longest
#: command clip, :data:`~navir_avsr.media.spec.MAX_CLIP_SECONDS`). Anything longer is a recording
#: holding many commands, or none: it is refused, not read as one sentence.
MAX_RECOGNIZE_SECONDS: float = 4 * MAX_CLIP_SECONDS

class RecognitionError(NavirError, ValueError):
    """Input the recognizer cannot turn into a trustworthy answer (see the module docstring)."""


def model_path(name_or_path: str | os.PathLike) -> Path:
    """The ``.pt`` a shipped name or a path refers to.

    Raises:
        ModelFileError: a shipped name whose model is not in the package, a missing file (a path: anything
            with a folder or a suffix in it), or an unknown name.
    """
    s = os.fspath(name_or_path)
    if s in SHIPPED:
        p = models_dir() / f"{s}.pt"
        if not p.is_file():
            raise ModelFileError(f"the {s!r} model is not shipped in this navir_avsr ({p} is missing; "
                                 f"it was not trained). Shipped here: {', '.join(shipped_models()) or 'none'}")
        return p
    p = Path(s).expanduser()
    if not p.exists():
        if len(p.parts) > 1 or p.suffix:  # a path, not a name: say which file is missing, not that names are wrong
            raise ModelFileError(f"{s}: no such model file"
                                 + ("" if p.parent.is_dir() else f" (there is no folder {p.parent})"))
        raise ModelFileError(f"no model named {s!r}: expected one of {', '.join(SHIPPED)} or a path to a .pt file")
    if p.is_dir():
        raise ModelFileError(f"{p} is a folder; give the model's .pt file")
    return p


@dataclass(frozen=True)
class Recognition:
    """One decoded command.

    Attributes:
        sentence: the grammatical sentence decoded (constrained beam search).
        command: its :class:`Command`.
        score: log-probability of the sentence under the CTC model.
        score_per_window: ``score`` divided by the number of windows (comparable across lengths).
        fallback: None, or how the decoder forced a sentence when no hypothesis completed
            (``extend``, ``shorten``, ``shortest``).
        greedy: the unconstrained greedy CTC reading (may be ungrammatical).
        n_windows: windows the clip gave.
        modality: the model's streams.
    """

    sentence: str
    command: Command | None
    score: float
    score_per_window: float
    fallback: str | None
    greedy: str
    n_windows: int
    modality: str

    @property
    def reliable(self) -> bool:
        """The beam completed the sentence on its own and the greedy reading agrees with it."""
        return self.fallback is None and self.greedy == self.sentence

    @property
    def outside(self) -> bool:
        """The greedy reading holds the filler: words outside the commands were said (a model trained
        on chatter; ``sentence`` is then only the nearest command, not what was said)."""
        from .decode import FILLER

        return FILLER in self.greedy.split()

    def to_dict(self) -> dict:
        return {"sentence": self.sentence, "command": None if self.command is None else self.command.to_dict(),
                "score": self.score, "score_per_window": self.score_per_window, "fallback": self.fallback,
                "greedy": self.greedy, "reliable": self.reliable, "outside": self.outside, "n_windows": self.n_windows,
                "modality": self.modality}


def _check_length(what_lasts: str, stream, rate: float) -> None:
    # Before feature extraction, whose cost grows with the input: a long recording fails at once.
    n = np.shape(stream)[0] if stream is not None and np.ndim(stream) >= 1 else 0
    if n / rate > MAX_RECOGNIZE_SECONDS:
        raise RecognitionError(f"{what_lasts} {n / rate:.1f} s, longer than the {MAX_RECOGNIZE_SECONDS:g} s one "
                               f"command may (MAX_RECOGNIZE_SECONDS); cut the recording into commands first")


@dataclass
class Recognizer:
    """A trained model, its feature config and the constrained decoder.

    Build with :meth:`load`.  Calling the instance, ``rec(audio, frames)``,
    returns the sentence (16 kHz audio assumed), as
    :class:`navir_env.wrappers.DecodeCommand` expects.
    """

    model: object
    features: object  # FeatureConfig
    name: str
    path: Path | None = None
    card: dict = field(default_factory=dict)
    beam: int = 8
    backend: str = "torch"
    grammar: Grammar = NAVIR

    def __post_init__(self) -> None:
        from .decode import BeamDecoder

        self.decoder = BeamDecoder(self.grammar, beam=self.beam, filler=bool(self.model.config.get("filler")))
        self._integer = None
        if self.backend in ("integer", "akida"):
            from .nn.integer import IntegerNavir
            from .nn.quant import is_quantized

            if not is_quantized(self.model):
                raise ModelFileError(f"{self.name}: the {self.backend} backend needs a QAT model; this one is float")
            self._integer = IntegerNavir.from_model(self.model)
            if self.backend == "akida":
                from .nn.akida_engine import EngineNavir, build_parts

                self._integer = EngineNavir(build_parts(self._integer, self.features))
        elif self.backend != "torch":
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.model.vocab_size != len(self.decoder.vocab):
            raise ModelFileError(f"{self.name}: model emits {self.model.vocab_size} logits, the {self.grammar.name} "
                                 f"vocabulary needs {len(self.decoder.vocab)}")

    # -- loading -------------------------------------------------------------------
    @classmethod
    def load(cls, name_or_path: str | os.PathLike = "av", *, beam: int = 8, threads: int | None = None,
             backend: str = "torch") -> Recognizer:
        """A shipped model (``av``, ``audio``, ``video``) or a navir ``.pt`` file (checkpoints too).

        The decoder searches the grammar the file records (``config["grammar"]``: NAVIR,
        or GRID for a model trained on ``--corpus grid:ROOT``).

        Args:
            backend: ``torch`` (fake-quantized forward for QAT models), ``integer``
                (the exported integer layers of :mod:`navir_avsr.model.nn.integer`, the
                Akida arithmetic; QAT models only, slower) or ``akida`` (the same layers on
                BrainChip's engine, software backend, :mod:`navir_avsr.model.nn.akida_engine`;
                needs the ``akida`` extra).
            threads: torch threads to use (None leaves torch's setting alone).

        Loading sets ``ONEDNN_PRIMITIVE_CACHE_CAPACITY`` to :data:`ONEDNN_PRIMITIVE_CACHE_CAPACITY` unless it is
        set already, so that the process's oneDNN keeps every primitive the clip lengths make.

        Raises:
            ModelFileError: unknown name, missing, corrupt or foreign file.
        """
        import torch

        from navir_avsr.lang.grammar import GrammarError, grammar_named

        from .features import FeatureConfig
        from .modelio import build_model, load_model_file

        if threads is not None:
            torch.set_num_threads(threads)
        # oneDNN reads it once, at its first primitive in the process: set before this model decodes
        os.environ.setdefault("ONEDNN_PRIMITIVE_CACHE_CAPACITY", str(ONEDNN_PRIMITIVE_CACHE_CAPACITY))
        path = model_path(name_or_path)
        blob = load_model_file(path)
        model = build_model(blob, source=str(path))
        fc = dict(blob["config"].get("features") or {})
        if "frame_size" in fc:
            fc["frame_size"] = tuple(fc["frame_size"])
        try:
            features = FeatureConfig(**fc)
        except (TypeError, ValueError) as exc:
            raise ModelFileError(f"{path}: feature config not understood: {exc}") from None
        try:
            grammar = grammar_named(blob["config"].get("grammar", "navir"))
        except GrammarError as exc:
            raise ModelFileError(f"{path}: {exc}") from None
        card_path = path.with_suffix(".json")
        card = {}
        if card_path.is_file():
            try:
                card = json.loads(card_path.read_text())
            except (OSError, ValueError):
                card = {}  # the card is documentation; the .pt's own config is what we trust
        name = os.fspath(name_or_path) if os.fspath(name_or_path) in SHIPPED else path.stem
        return cls(model, features, name, path, card, beam, backend, grammar)

    @property
    def modality(self) -> str:
        return self.model.modality

    @property
    def needs_audio(self) -> bool:
        return self.model.uses_audio

    @property
    def needs_video(self) -> bool:
        return self.model.uses_video

    @property
    def quantized(self) -> bool:
        from .nn.quant import is_quantized

        return is_quantized(self.model)

    # -- recognition ---------------------------------------------------------------
    def features_of(self, audio: np.ndarray | None = None, sample_rate: int = SAMPLE_RATE,
                    frames: np.ndarray | None = None):
        """The model's :class:`ClipFeatures` for the streams it reads (input checked)."""
        from .features import FeatureError, extract

        if self.needs_audio and audio is None:
            raise RecognitionError(f"the {self.name!r} model ({self.modality}) needs audio; none was given")
        if self.needs_video and frames is None:
            raise RecognitionError(f"the {self.name!r} model ({self.modality}) needs lip frames; none were given")
        if sample_rate is None or not (isinstance(sample_rate, (int, np.integer)) or float(sample_rate).is_integer()) \
                or int(sample_rate) <= 0:
            raise RecognitionError(f"sample_rate must be a positive whole number of Hz, got {sample_rate!r}")
        _check_length("audio lasts", audio if self.needs_audio else None, int(sample_rate))
        _check_length("lip frames last", frames if self.needs_video else None, FPS)
        try:
            return extract(audio if self.needs_audio else None, int(sample_rate),
                           frames if self.needs_video else None, self.features)
        except FeatureError as exc:
            raise RecognitionError(str(exc)) from None

    def logits(self, audio: np.ndarray | None = None, sample_rate: int = SAMPLE_RATE,
               frames: np.ndarray | None = None, use: str | None = None) -> np.ndarray:
        """(windows, V) logits of one clip (a fusion model's: its log-probabilities, :meth:`combine`).

        ``use``: a fusion model's one head to read (``audio``, ``video`` or ``av``), e.g. ``audio``
        when the camera sees no face; None, the gate's mixture.
        """
        feats = self.features_of(audio, sample_rate, frames)
        if self._integer is not None:
            from .nn.navir import model_inputs

            x, _ = model_inputs(self.model, [feats])
            out = self._integer(**{k: v.numpy() for k, v in x.items()})
        else:
            out = self.model.predict(feats)
        if not np.all(np.isfinite(out)):
            raise RecognitionError("the model produced non-finite logits on this input")
        return self.combine(out, use)

    @property
    def fused(self) -> bool:
        """Whether the model has a fusion head (fused, audio-only and video-only heads and a gate)."""
        return bool(getattr(self.model, "fused", False))

    def combine(self, head_output: np.ndarray, use: str | None = None) -> np.ndarray:
        """The head's raw output as the (windows, V) logits the decoder reads.

        A single head's logits pass through; a fusion head's (windows, 3V + 3) become the gate's
        mixture of its heads' log-probabilities, or one head's (``use``;
        :func:`navir_avsr.model.nn.navir.fuse`).

        Raises:
            RecognitionError: ``use`` given for a model without a fusion head, or not a head's name.
        """
        if not self.fused:
            if use is not None:
                raise RecognitionError(f"the {self.name!r} model has one head; use={use!r} needs a fusion model")
            return head_output
        try:
            return self.model.log_probs(np.asarray(head_output, dtype=np.float64), use)
        except ValueError as exc:
            raise RecognitionError(str(exc)) from None

    def run_part(self, part: str, x: np.ndarray) -> np.ndarray:
        """One part of the network (``image``, ``video``, ``spec``, ``head``) on this recognizer's backend.

        The layouts of :func:`navir_avsr.model.nn.integer.run_parts`, numpy in and out; what
        :class:`navir_avsr.model.streaming.StreamingDecode` runs a few windows at a time.
        """
        if self._integer is not None:
            return self._integer.run_part(part, x)
        return self.model.run_part(part, x)

    def decode(self, logits: np.ndarray) -> Recognition:
        """The constrained beam search (and the greedy reading beside it) over one clip's (windows, V) logits.

        Raises:
            RecognitionError: non-finite logits.
        """
        from .decode import greedy_decode

        if not np.all(np.isfinite(logits)):
            raise RecognitionError("the model produced non-finite logits on this input")
        d = self.decoder(logits)
        g = greedy_decode(logits, self.decoder.vocab)
        n = int(logits.shape[0])
        return Recognition(d.sentence, d.command, float(d.score),
                           float(d.score) / n if math.isfinite(d.score) else -math.inf,
                           d.fallback, g.sentence, n, self.modality)

    def recognize(self, audio: np.ndarray | None = None, sample_rate: int = SAMPLE_RATE,
                  frames: np.ndarray | None = None, use: str | None = None) -> Recognition:
        """Decode one spoken command.

        Args:
            audio: mono waveform (float in [-1, 1] or integer PCM), any rate.
            sample_rate: its rate in Hz (resampled to the model's 16 kHz).
            frames: (T, H, W) or (T, H, W, C) lip frames at 25 fps, any size (resized).
            use: a fusion model's one head (``audio``, ``video``, ``av``); None: the gate's mixture.

        Raises:
            RecognitionError: a stream the model needs is missing; empty, silent,
                NaN/inf or mis-shaped input; audio and frames of different durations;
                a stream longer than :data:`MAX_RECOGNIZE_SECONDS`.
        """
        return self.decode(self.logits(audio, sample_rate, frames, use))

    def __call__(self, audio: np.ndarray | None, frames: np.ndarray | None = None) -> str:
        """``(audio at 16 kHz, frames) -> sentence``, the callable ``DecodeCommand`` takes."""
        return self.recognize(audio, self.features.sample_rate, frames).sentence

    def info(self) -> dict:
        """Name, modality, quantization, parameter count, file size (for reports)."""
        return {"name": self.name, "path": None if self.path is None else str(self.path), "modality": self.modality,
                "grammar": self.grammar.name,
                "quant": "hybrid" if self.quantized else None, "backend": self.backend, "fusion": self.fused,
                "streams": bool(self.features.streams),
                "params": int(sum(p.numel() for p in self.model.parameters())),
                "file_bytes": None if self.path is None else self.path.stat().st_size}
