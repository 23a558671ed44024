"""Model inputs: log-mel spectrograms, normalised lip frames, aligned windows.

Spectrogram: 112 mel bands, 10 ms hop, 32 ms Hann window (512 points at
16 kHz, the paper's NAVIR analysis length: 1024 points at 32 kHz).  The STFT
is ``scipy.fft.rfft`` over strided frames (float32 throughout, one worker: 4x
faster than ``numpy.fft`` here) and the filterbank is Slaney's mel
filterbank, computed here with the formula of ``librosa.filters.mel``
(``htk=False, norm='slaney'``; ``tests/navir_avsr/test_features.py`` checks it against
librosa when librosa is installed).  Why not call librosa: importing it costs
about a second (numba), it is not a dependency of the package, and the two
pieces we need are 30 lines of numpy; a 3 s clip takes under 1 ms this way
(the mel product is a sparse one, see ``_sparse_filterbank``).

Spectrogram bin ``j`` covers ``[j*hop, (j+1)*hop)``: the audio is padded by
``(win - hop)/2`` on both sides so frame ``j`` is centred at ``(j + 1/2)*hop``.
At 25 fps one video frame is exactly 4 bins, which makes the alignment below
exact integer arithmetic.

Both streams enter the network as uint8, the AKD1000's input type: the log-mel
(dB) and the grey lip frames are each standardised over the clip and mapped
to ``clip(round(128 + 32*z), 0, 255)`` (+-4 standard deviations).  Per-clip
standardisation removes the recording level, the speaker's skin tone and the
lighting; it is what the first layer's ``uint8/255`` rescaling then sees.
With ``spec_lifter=K`` each frame keeps only its first K cepstral coefficients
(the envelope without the pitch-harmonic ripple) before normalisation.
With ``spec_norm="band"`` (the models trained on many voices) each mel band
first has its mean over the clip removed (cepstral mean normalisation on the
mel axis): a fixed colouring of the signal (a microphone's response, a
synthesizer's spectral tilt, a room's static colouring) is a constant offset
per band in dB, so it cancels, and the clip is then standardised as a whole.

Aligned windowing (paper Section III-B): video window ``W`` frames, step ``S``
frames; window ``k`` starts at frame ``k*S - (W - S)//2`` so that its centre
follows the step grid, frames outside the clip repeat the edge frame, and
there are ``ceil(T/S)`` windows.  The audio window of ``A`` bins is centred on
the same time as its video window (``4*start + 2*W - A/2`` when A is even);
bins outside the clip repeat the edge bin (the clip's silence).

Defaults: ``W=18`` and ``A=60`` from the paper's NAVIR column, but ``S=3``
instead of 6.  The longest NAVIR sentence has 7 words and its shortest
renderings last about 2 s (50 frames): with ``S=6`` that is 9 windows (6
without edge padding), barely the 7 that CTC needs with no blank at all;
with ``S=3`` it is 17 windows, 2.4 per word, room for the blanks between
words and for the repeats that CTC collapses.  A 3 s clip gives 25 windows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
import scipy.fft

from navir_avsr.errors import NavirError
from navir_avsr.media.spec import FPS, SAMPLE_RATE

__all__ = [
    "FeatureConfig",
    "ClipFeatures",
    "FeatureError",
    "mel_filterbank",
    "mel_centres",
    "log_mel",
    "to_uint8",
    "spec_to_uint8",
    "lifter",
    "SPEC_NORMS",
    "FRAME_NORMS",
    "sliding_normalise",
    "SLIDING_FLOOR",
    "MAX_MISMATCH_S",
    "assemble",
    "normalise_frames",
    "window_layout",
    "window_starts",
    "window_frames",
    "audio_windows",
    "extract",
    "with_spec",
]


class FeatureError(NavirError, ValueError):
    """Input that cannot be turned into model features (empty, silent, NaN, bad shape)."""


#: Spectrogram normalisations: ``clip`` (standardise the whole log-mel), ``band``
#: (remove each band's mean over the clip first) or ``sliding`` (band means and scale
#: from a causal context, :func:`sliding_normalise`: what streaming decoding needs).
SPEC_NORMS: tuple[str, ...] = ("clip", "band", "sliding")
#: Lip-frame normalisations: ``clip`` (standardise over the clip) or ``sliding`` (each
#: frame from a causal context of frames, :func:`sliding_normalise`).
FRAME_NORMS: tuple[str, ...] = ("clip", "sliding")
#: The most the audio and the lip frames of one clip may differ in duration, in seconds
#: (more would pair words with the wrong lips; see :func:`assemble`).
MAX_MISMATCH_S = 0.25


@dataclass(frozen=True)
class FeatureConfig:
    """Feature and windowing parameters (see the module docstring for the choices)."""

    sample_rate: int = SAMPLE_RATE
    n_mels: int = 112
    hop: int = 160  # 10 ms
    win: int = 512  # 32 ms
    fmin: float = 0.0
    fmax: float = 8000.0
    fps: float = FPS
    frame_size: tuple[int, int] = (32, 64)  # (height, width) the image encoder sees
    video_window: int = 18  # W, frames
    video_step: int = 3  # S, frames
    audio_window: int = 60  # A, spectrogram bins
    silence_rms: float = 1e-5  # below this (-100 dBFS) the audio is called silent
    spec_norm: str = "clip"  # one of SPEC_NORMS
    spec_lifter: int = 0  # keep this many cepstral coefficients of each log-mel frame (0: all)
    frame_norm: str = "clip"  # one of FRAME_NORMS
    norm_context: int = 75  # sliding normalisation: frames of context (3 s), audio bins_per_frame x as many
    norm_lead: int = 13  # sliding normalisation: the first frames' context reaches this far (0.52 s)

    def __post_init__(self) -> None:
        if self.spec_norm not in SPEC_NORMS:
            raise ValueError(f"spec_norm must be one of {SPEC_NORMS}, got {self.spec_norm!r}")
        if self.frame_norm not in FRAME_NORMS:
            raise ValueError(f"frame_norm must be one of {FRAME_NORMS}, got {self.frame_norm!r}")
        if not 1 <= self.norm_lead <= self.norm_context:
            raise ValueError(f"need 1 <= norm_lead <= norm_context, got {self.norm_lead} and {self.norm_context}")
        if not 0 <= self.spec_lifter <= self.n_mels:
            raise ValueError(f"spec_lifter must lie in 0..n_mels ({self.n_mels}), got {self.spec_lifter}")
        object.__setattr__(self, "frame_size", tuple(int(x) for x in self.frame_size))
        bins_per_frame = self.sample_rate / self.hop / self.fps
        if abs(bins_per_frame - round(bins_per_frame)) > 1e-9:
            raise ValueError(f"hop {self.hop} at {self.sample_rate} Hz is not a whole number of bins per frame")
        if self.audio_window % 2 or self.video_window < 1 or self.video_step < 1:
            raise ValueError("audio_window must be even, video_window and video_step positive")
        if (self.win - self.hop) % 2:
            raise ValueError("win - hop must be even")

    @property
    def bins_per_frame(self) -> int:
        return round(self.sample_rate / self.hop / self.fps)

    @property
    def streams(self) -> bool:
        """Whether every feature depends only on the signal up to it (and :attr:`norm_lead` at the start).

        True when both streams are normalised ``sliding``: the windows of a growing
        recording can then be computed as it arrives (see :func:`sliding_normalise`).
        """
        return self.spec_norm == "sliding" and self.frame_norm == "sliding"

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass
class ClipFeatures:
    """Features of one clip, ready for :class:`navir_avsr.model.nn.NavirAVSR`.

    Attributes:
        frames: (T, h, w) uint8 normalised lip frames, or None.
        spec: (n_mels, n_bins) uint8 normalised log-mel, or None.
        frame_index: (N, W) int64 frame of each window position (edges repeated).
        spec_windows: (N, n_mels, A) uint8 audio window of each video window, or None.
        centres: (N,) float, the time in seconds each window is centred on.
    """

    frames: np.ndarray | None
    spec: np.ndarray | None
    frame_index: np.ndarray
    spec_windows: np.ndarray | None
    centres: np.ndarray
    config: FeatureConfig = field(default_factory=FeatureConfig)

    @property
    def n_windows(self) -> int:
        return int(self.frame_index.shape[0])


# --- spectrogram -------------------------------------------------------------

def _hz_to_mel(f: np.ndarray) -> np.ndarray:
    f = np.asarray(f, dtype=np.float64)
    f_sp, min_log_hz, min_log_mel, logstep = 200.0 / 3, 1000.0, 15.0, math.log(6.4) / 27.0
    return np.where(f < min_log_hz, f / f_sp, min_log_mel + np.log(np.maximum(f, 1e-12) / min_log_hz) / logstep)


def _mel_to_hz(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    f_sp, min_log_hz, min_log_mel, logstep = 200.0 / 3, 1000.0, 15.0, math.log(6.4) / 27.0
    return np.where(m < min_log_mel, m * f_sp, min_log_hz * np.exp(logstep * (m - min_log_mel)))


@lru_cache(maxsize=8)
def mel_filterbank(sample_rate: int, n_fft: int, n_mels: int, fmin: float, fmax: float) -> np.ndarray:
    """(n_mels, n_fft//2 + 1) Slaney mel filterbank, as ``librosa.filters.mel`` (htk=False, norm='slaney')."""
    fft_freqs = np.linspace(0, sample_rate / 2, 1 + n_fft // 2)
    mel_f = _mel_to_hz(np.linspace(_hz_to_mel(fmin), _hz_to_mel(fmax), n_mels + 2))
    fdiff = np.diff(mel_f)
    ramps = mel_f[:, None] - fft_freqs[None, :]
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    weights = np.maximum(0, np.minimum(lower, upper))
    weights *= (2.0 / (mel_f[2:] - mel_f[:-2]))[:, None]
    weights.setflags(write=False)
    return weights.astype(np.float32)


def mel_centres(cfg: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """(n_mels,) centre frequency in Hz of each mel band of :func:`mel_filterbank`."""
    return _mel_to_hz(np.linspace(_hz_to_mel(cfg.fmin), _hz_to_mel(cfg.fmax), cfg.n_mels + 2))[1:-1]


@lru_cache(maxsize=8)
def _sparse_filterbank(sample_rate: int, n_fft: int, n_mels: int, fmin: float, fmax: float):
    # Each mel triangle spans a few FFT bins (~2 non-zeros per bin in all), so a
    # CSR product is ~50x fewer operations than the dense one, and it stays on
    # this thread: OpenBLAS's threads contend badly on a busy 2-core machine
    # (a 0.2 ms product measured at 4 ms).
    from scipy.sparse import csr_matrix

    return csr_matrix(mel_filterbank(sample_rate, n_fft, n_mels, fmin, fmax))


@lru_cache(maxsize=8)
def _hann(n: int) -> np.ndarray:
    w = (0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)).astype(np.float32)  # periodic, as librosa
    w.setflags(write=False)
    return w


def _check_audio(audio: np.ndarray, sample_rate: int, cfg: FeatureConfig) -> np.ndarray:
    a = np.asarray(audio)
    if a.ndim == 2 and a.shape[1] <= 8:  # (samples, channels), as soundfile reads it
        a = a.mean(axis=1)
    if a.ndim != 1:
        raise FeatureError(f"audio must be 1-D (mono), got shape {a.shape}")
    if a.dtype.kind in "iu":
        a = a.astype(np.float32) / float(np.iinfo(a.dtype).max)
    a = a.astype(np.float32, copy=False)
    if a.size == 0:
        raise FeatureError("audio is empty")
    if not np.all(np.isfinite(a)):
        raise FeatureError("audio holds NaN or infinite samples")
    if sample_rate != cfg.sample_rate:
        from navir_avsr.media.io import resample

        a = resample(a, int(sample_rate), cfg.sample_rate)
    if a.size < cfg.hop:
        raise FeatureError(f"audio too short: {a.size} samples, less than one {cfg.hop}-sample hop")
    rms = float(np.sqrt(np.mean(np.square(a, dtype=np.float64))))
    if rms < cfg.silence_rms:
        raise FeatureError(f"audio is silent (RMS {rms:.2e} < {cfg.silence_rms:.0e}); nothing to recognise")
    return a


def log_mel(audio: np.ndarray, sample_rate: int = SAMPLE_RATE, cfg: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """(n_mels, len // hop) log-mel power in dB; bin j covers samples [j*hop, (j+1)*hop).

    Resamples to ``cfg.sample_rate`` if needed.

    Raises:
        FeatureError: empty, NaN/inf, silent or multi-channel-ambiguous audio.
    """
    a = _check_audio(audio, sample_rate, cfg)
    pad = (cfg.win - cfg.hop) // 2
    a = np.pad(a, pad, mode="reflect" if a.size > pad else "constant")
    n_bins = (a.size - 2 * pad) // cfg.hop
    frames = np.lib.stride_tricks.as_strided(a, (n_bins, cfg.win), (a.strides[0] * cfg.hop, a.strides[0]),
                                             writeable=False)
    spec = scipy.fft.rfft(frames * _hann(cfg.win), axis=1, workers=1)
    power = (spec.real**2 + spec.imag**2).astype(np.float32)
    mel = _sparse_filterbank(cfg.sample_rate, cfg.win, cfg.n_mels, cfg.fmin, cfg.fmax) @ power.T  # (n_mels, bins)
    # A floor keeps log finite and bounds the range: 100 dB under the loudest bin, or, for the
    # causal normalisation, a fixed one (the loudest bin is not known until the recording ends).
    if cfg.spec_norm == "sliding":
        floor = SLIDING_FLOOR
    else:
        floor = max(float(mel.max()) * 1e-10, 1e-20)
    return (10.0 * np.log10(np.maximum(mel, floor))).astype(np.float32)


#: Mel power floor of the ``sliding`` normalisation, -100 dB: speech recorded at the corpus's
#: level peaks at +16..+19 dB in these units, so the floor sits about as far under it as the
#: ``clip`` floor (100 dB under the loudest bin) does.
SLIDING_FLOOR = 1e-10


def to_uint8(x: np.ndarray) -> np.ndarray:
    """Standardise over the whole array and map to uint8 as ``clip(round(128 + 32 z), 0, 255)``."""
    x = np.asarray(x, dtype=np.float32)
    mean, std = float(x.mean(dtype=np.float64)), max(float(x.std(dtype=np.float64)), 1e-6)
    z = x * np.float32(32.0 / std)  # in place from here on: this runs on every clip
    z += np.float32(128.0 - 32.0 * mean / std)
    np.clip(z, 0, 255, out=z)
    return np.rint(z, out=z).astype(np.uint8)


def lifter(log_mel_db: np.ndarray, keep: int) -> np.ndarray:
    """Each frame's log-mel smoothed along frequency: its first ``keep`` cepstral coefficients only.

    An orthonormal DCT-II over the mel axis, the higher coefficients zeroed, and
    back.  What goes is the fine ripple of the voice's pitch harmonics; the
    spectral envelope (formants) stays.
    """
    import scipy.fft

    c = scipy.fft.dct(np.asarray(log_mel_db, dtype=np.float32), type=2, axis=0, norm="ortho")
    c[keep:] = 0.0
    return scipy.fft.idct(c, type=2, axis=0, norm="ortho").astype(np.float32)


def sliding_normalise(x: np.ndarray, context: int, lead: int, per_row: bool) -> np.ndarray:
    """``x`` (rows, T) standardised at each step t over a causal context, as uint8 (see :func:`to_uint8`).

    Step t's mean and standard deviation come from the steps ``[hi - context + 1, hi]``
    (clipped at 0), where ``hi = max(t, lead - 1)`` (clipped at ``T - 1``): the last
    ``context`` steps up to t, except that the first steps share the context of the first
    ``lead`` ones, so that the start of a recording is not standardised on a handful of
    steps. With ``per_row`` each row (mel band) has its own mean, removed, and the
    standard deviation is that of the remainder over all rows (the ``band`` normalisation,
    made causal); else one mean and deviation cover all rows (lip pixels).

    Contract, which streaming decoding relies on: step t's output depends only on
    ``x[:, :max(t, lead - 1) + 1]``, so a prefix of a recording gives the same first
    columns as the whole (once the prefix holds at least ``lead`` steps).
    """
    x = np.asarray(x, dtype=np.float64)
    rows, n = x.shape
    hi = np.minimum(np.maximum(np.arange(n), lead - 1), n - 1)
    lo = np.maximum(hi - context + 1, 0)
    count = (hi - lo + 1).astype(np.float64)
    zero = np.zeros((rows, 1))
    c1 = np.concatenate([zero, np.cumsum(x, axis=1)], axis=1)
    c2 = np.concatenate([zero, np.cumsum(x * x, axis=1)], axis=1)
    s1, s2 = c1[:, hi + 1] - c1[:, lo], c2[:, hi + 1] - c2[:, lo]  # (rows, n): each step's context sums
    if per_row:
        mean = s1 / count
        var = np.maximum((s2 / count - mean * mean).mean(axis=0), 0.0)  # spread left once each row's mean is gone
    else:
        mean = s1.sum(axis=0) / (count * rows)
        var = np.maximum(s2.sum(axis=0) / (count * rows) - mean * mean, 0.0)
    z = (x - mean) / np.maximum(np.sqrt(var), 1e-6)
    return np.clip(np.rint(128.0 + 32.0 * z), 0, 255).astype(np.uint8)


def spec_to_uint8(log_mel_db: np.ndarray, cfg: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """A (n_mels, n_bins) log-mel in dB as the model's uint8 input, normalised as ``cfg.spec_norm`` says."""
    x = np.asarray(log_mel_db, dtype=np.float32)
    if cfg.spec_lifter:
        x = lifter(x, cfg.spec_lifter)
    if cfg.spec_norm == "sliding":
        bpf = cfg.bins_per_frame
        return sliding_normalise(x, cfg.norm_context * bpf, cfg.norm_lead * bpf, per_row=True)
    if cfg.spec_norm == "band":
        x = x - x.mean(axis=1, keepdims=True, dtype=np.float64).astype(np.float32)
    return to_uint8(x)


# --- lip frames ----------------------------------------------------------------

def normalise_frames(frames: np.ndarray, cfg: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """(T, H, W[, 3]) lip frames -> (T, h, w) uint8 standardised over the clip (``cfg.frame_norm``
    ``clip``) or each over its causal context of frames (``sliding``, :func:`sliding_normalise`).

    Colour frames are converted to grey (mean of channels); frames of another
    size than ``cfg.frame_size`` are resized with ``cv2.resize`` (INTER_AREA,
    the right filter for shrinking; the corpus renders 44x88 and the model
    reads 32x64).  Float frames are taken as [0, 1] intensities.

    Raises:
        FeatureError: no frames, a bad shape, or NaN.
    """
    f = np.asarray(frames)
    if f.ndim == 4 and f.shape[-1] in (1, 3, 4):
        f = f[..., :3].mean(axis=-1) if f.shape[-1] > 1 else f[..., 0]
    if f.ndim != 3:
        raise FeatureError(f"lip frames must be (T, H, W) or (T, H, W, C), got shape {np.asarray(frames).shape}")
    if f.shape[0] == 0 or f.shape[1] < 2 or f.shape[2] < 2:
        raise FeatureError(f"no usable lip frames (shape {f.shape})")
    if f.dtype.kind == "f" and not np.all(np.isfinite(f)):
        raise FeatureError("lip frames hold NaN or infinite values")
    f = f.astype(np.float32, copy=False)
    h, w = cfg.frame_size
    t, fh, fw = f.shape
    if (fh, fw) != (h, w):
        import cv2

        if fh >= h and fw >= w:
            # Shrinking with INTER_AREA never mixes rows across a frame boundary
            # (frame k's rows map exactly onto output rows k*h..), so one call on
            # the frames stacked vertically equals one call per frame, faster.
            f = cv2.resize(f.reshape(t * fh, fw), (w, t * h), interpolation=cv2.INTER_AREA).reshape(t, h, w)
        else:
            f = np.stack([cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for x in f])
    if cfg.frame_norm == "sliding":
        return sliding_normalise(f.reshape(t, h * w).T, cfg.norm_context, cfg.norm_lead, per_row=False).T \
            .reshape(t, h, w)
    return to_uint8(f)


# --- windowing -------------------------------------------------------------------

def window_layout(n_frames: int, cfg: FeatureConfig = FeatureConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Aligned windows for a clip of ``n_frames`` video frames.

    Returns:
        frame_index: (N, W) frame indices (clamped at the edges), N = ceil(T/S).
        bin_start: (N,) first spectrogram bin of each audio window (may be
            negative or run past the end: the caller clamps).
        centres: (N,) window centre in seconds, shared by both streams.
    """
    if n_frames < 1:
        raise FeatureError("a clip needs at least one frame")
    W, S = cfg.video_window, cfg.video_step
    start, bin_start = window_starts(np.arange(math.ceil(n_frames / S)), cfg)
    centres = (start + W / 2) / cfg.fps
    return window_frames(start, n_frames, cfg), bin_start, centres


def window_frames(start: np.ndarray, n_frames: int, cfg: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """(N, W) int64 frame indices of windows whose first frames are ``start``, clamped to a clip of ``n_frames``
    (edge frames repeat)."""
    return np.clip(np.asarray(start)[:, None] + np.arange(cfg.video_window)[None, :], 0, n_frames - 1).astype(np.int64)


def window_starts(windows: np.ndarray, cfg: FeatureConfig = FeatureConfig()) -> tuple[np.ndarray, np.ndarray]:
    """First video frame and first spectrogram bin of windows ``windows`` (indices), not clamped to any clip.

    Window k reads frames ``start .. start + video_window - 1`` and bins ``bin_start ..
    bin_start + audio_window - 1``; neither depends on the clip's length, only the clamping
    at its edges does (:func:`window_layout`).
    """
    W, S, bpf = cfg.video_window, cfg.video_step, cfg.bins_per_frame
    start = np.asarray(windows, dtype=np.int64) * S - (W - S) // 2
    return start, bpf * start + (bpf * W) // 2 - cfg.audio_window // 2


def audio_windows(spec: np.ndarray, bin_start: np.ndarray, A: int) -> np.ndarray:
    """(N, n_mels, A) windows of a (n_mels, n_bins) spectrogram from ``bin_start``; bins outside repeat the edge."""
    idx = np.clip(bin_start[:, None] + np.arange(A)[None, :], 0, spec.shape[1] - 1)
    return np.ascontiguousarray(spec[:, idx].transpose(1, 0, 2))  # (N, n_mels, A)


def extract(audio: np.ndarray | None = None, sample_rate: int = SAMPLE_RATE, frames: np.ndarray | None = None,
            cfg: FeatureConfig = FeatureConfig(), max_mismatch_s: float = MAX_MISMATCH_S) -> ClipFeatures:
    """Features and aligned windows of one clip; either stream may be absent.

    With both streams, the video frame count defines the windows and the
    audio windows follow them in time (a short mismatch in length is covered
    by edge repetition).  With audio alone the clip length in frames is
    ``ceil(duration * fps)``.

    Raises:
        FeatureError: both streams absent, streams whose durations differ by
            more than ``max_mismatch_s``, or bad audio/frames (see
            :func:`log_mel`, :func:`normalise_frames`).
    """
    if audio is None and frames is None:
        raise FeatureError("give audio, lip frames, or both")
    spec = spec_to_uint8(log_mel(audio, sample_rate, cfg), cfg) if audio is not None else None
    vid = normalise_frames(frames, cfg) if frames is not None else None
    return assemble(spec, vid, cfg, max_mismatch_s)


def assemble(spec: np.ndarray | None, frames: np.ndarray | None, cfg: FeatureConfig = FeatureConfig(),
             max_mismatch_s: float = MAX_MISMATCH_S) -> ClipFeatures:
    """Aligned windows over a normalised uint8 spectrogram and/or uint8 lip frames (see :func:`extract`).

    Raises:
        FeatureError: both absent, or streams whose durations differ by more than ``max_mismatch_s``.
    """
    vid = frames
    if spec is None and vid is None:
        raise FeatureError("give a spectrogram, lip frames, or both")
    if spec is not None and vid is not None:
        a_s, v_s = spec.shape[1] * cfg.hop / cfg.sample_rate, vid.shape[0] / cfg.fps
        if abs(a_s - v_s) > max_mismatch_s:
            # Edge repetition would quietly pair words with the wrong lips.
            raise FeatureError(f"audio lasts {a_s:.2f} s but the lip frames {v_s:.2f} s "
                               f"({vid.shape[0]} at {cfg.fps:g} fps); they must cover the same clip")
    n_frames = vid.shape[0] if vid is not None else math.ceil(spec.shape[1] / cfg.bins_per_frame)
    frame_index, bin_start, centres = window_layout(n_frames, cfg)
    spec_windows = audio_windows(spec, bin_start, cfg.audio_window) if spec is not None else None
    return ClipFeatures(vid, spec, frame_index, spec_windows, centres, cfg)


def with_spec(features: ClipFeatures, spec: np.ndarray) -> ClipFeatures:
    """``features`` with its (n_mels, n_bins) uint8 spectrogram replaced and its audio windows cut anew.

    For augmentations that act on the whole spectrogram (training); the window
    layout is the one :func:`extract` gave, so audio and video stay aligned.
    """
    cfg = features.config
    if spec.shape != features.spec.shape:
        raise FeatureError(f"spectrogram shape {spec.shape} differs from the clip's {features.spec.shape}")
    n_frames = (features.frames.shape[0] if features.frames is not None
                else math.ceil(spec.shape[1] / cfg.bins_per_frame))
    _, bin_start, _ = window_layout(n_frames, cfg)
    return replace(features, spec=spec, spec_windows=audio_windows(spec, bin_start, cfg.audio_window))
