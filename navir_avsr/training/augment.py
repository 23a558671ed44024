"""Training-time augmentation: noise, rooms, microphones, tempo, voices, lips, camera faults.

Waveform (before features), in this order:

* room reverberation (``room_p``): the clean speech convolved with one of a
  bank of shoebox impulse responses, RT60 0.15-1.0 s
  (:mod:`navir_avsr.speech.room`, drawn from the train seed family);
* additive noise (``aug_ratio`` of the clips of a noisy run): a draw of a
  :class:`NoiseBank` (machinery, babble, white, pink, or a mixture) at an
  SNR from ``snrs_db``;
* a random microphone (``mic_p``): a smooth random response, a spectral tilt
  of -6..+6 dB per octave plus three peaks or dips of up to 9 dB, and for
  half of them a band limit (high-pass 80-400 Hz, low-pass 2.8-7.5 kHz, as a
  telephone or a cheap headset);
* a lossy channel (``codec_p``, :func:`codec_channel`): AAC, MP3 or Opus at a
  low bit-rate (:mod:`navir_avsr.media.codec`), half the time after a telephone's
  8 kHz band.

Lip frames: the paper's flip and temporal jitter, a lip-appearance warp
(``geom_p``), and for audio-visual models a camera fault (``video_fault_p``,
:mod:`navir_avsr.speech.camera`, of random strength, or the lips frozen on one
frame) so the model learns to lean on the audio when the lips fail.

Total loss of one stream, for models that must weigh their streams (a fusion head):
``video_loss_p`` replaces the lips by what a camera gives when it sees no mouth
(:data:`VIDEO_LOSSES`: a grey, black or noise picture, the whole crop occluded, a face-less
patch of skin), over the whole clip or a stretch of it; ``audio_fault_p`` gives the
microphone a fault (:data:`AUDIO_FAULTS`: a dead microphone's hiss, clipping, noise at
-20 dB), and not both in one clip: the other stream must still carry the command.

Features: a tempo change that keeps pitch and formants (``tempo_p``: the
log-mel and the frames resampled in time by 0.8-1.25, see
:func:`stretch_tempo`), then a vocal-tract-length warp of the log-mel and
SpecAugment masks (``spec_p``, :func:`spec_augment`).
"""

from __future__ import annotations

import math

import numpy as np

from navir_avsr.media.spec import SAMPLE_RATE

__all__ = ["TRAIN_SNRS", "NoiseBank", "RoomBank", "augment_clip", "augment_features", "lip_appearance", "warp_mel",
           "spec_augment", "random_microphone", "stretch_tempo", "camera_fault", "TEMPO_RANGE", "ROOM_RT60",
           "VIDEO_LOSSES", "AUDIO_FAULTS", "DROWNED_SNR_DB", "video_loss", "audio_fault", "codec_channel",
           "PHONE_RATE", "TRAINING_FAULTS"]

TRAIN_SNRS: tuple[float, ...] = (-15.0, -10.0, -5.0, 0.0)
#: Tempo factors of :func:`stretch_tempo` (> 1: faster).
TEMPO_RANGE: tuple[float, float] = (0.8, 1.25)
#: RT60 range of the training rooms, seconds.
ROOM_RT60: tuple[float, float] = (0.15, 1.0)


#: The camera faults of ``video_fault_p`` (of :data:`navir_avsr.speech.camera.DEGRADATIONS`, those that
#: leave part of the lips; a fixed list, so a recipe's augmentation stays what it was when faults are added).
TRAINING_FAULTS: tuple[str, ...] = ("blur", "occlusion", "drop", "turn")
#: What a camera gives when it sees no mouth (``video_loss_p``).
VIDEO_LOSSES: tuple[str, ...] = ("grey", "black", "noise", "occluded", "no_face")
#: Microphone faults up to total loss (``audio_fault_p``).
AUDIO_FAULTS: tuple[str, ...] = ("dead", "clipped", "drowned")
#: SNR of a ``drowned`` clip, dB.
DROWNED_SNR_DB = -20.0


def video_loss(frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The lips replaced by one of :data:`VIDEO_LOSSES`, over the whole clip or (half the time) a stretch of it."""
    out = frames.copy()
    t, h, w = frames.shape[:3]
    kind = VIDEO_LOSSES[int(rng.integers(len(VIDEO_LOSSES)))]
    if kind == "grey":
        fill = np.full((h, w), int(rng.integers(90, 170)), np.uint8)
    elif kind == "black":
        fill = np.full((h, w), int(rng.integers(0, 12)), np.uint8)
    elif kind == "noise":
        fill = None
    elif kind == "occluded":  # a hand or a mask over the whole crop: flat, with a little texture
        fill = np.clip(rng.normal(rng.uniform(40, 220), 6, (h, w)), 0, 255).astype(np.uint8)
    else:  # no face: skin-like texture without a mouth (a cheek, the neck), smooth and still
        import cv2

        base = rng.normal(rng.uniform(90, 200), 25, (max(h // 8, 2), max(w // 8, 2))).astype(np.float32)
        fill = np.clip(cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)
    a, b = 0, t
    if rng.random() < 0.5 and t > 4:
        a = int(rng.integers(0, t - 2))
        b = int(rng.integers(a + 2, t + 1))
    for i in range(a, b):
        out[i] = rng.integers(0, 256, (h, w), dtype=np.uint8) if fill is None else fill
    return out


def audio_fault(audio: np.ndarray, rng: np.random.Generator, bank: NoiseBank | None) -> np.ndarray:
    """One of :data:`AUDIO_FAULTS`: a dead microphone (its hiss alone, -70..-50 dBFS), hard clipping of
    the speech amplified 10-40x, or noise from ``bank`` (white noise without one) at :data:`DROWNED_SNR_DB`."""
    from navir_avsr.speech.noise import mix

    kind = AUDIO_FAULTS[int(rng.integers(len(AUDIO_FAULTS)))]
    if kind == "dead":
        return (10 ** (rng.uniform(-70, -50) / 20) * rng.standard_normal(audio.size)).astype(np.float32)
    if kind == "clipped":
        limit = float(np.abs(audio).max()) / rng.uniform(10, 40)
        return np.clip(audio, -limit, limit).astype(np.float32)
    noise = bank.segment(audio.size, rng) if bank is not None else rng.standard_normal(audio.size).astype(np.float32)
    return mix(audio, noise, DROWNED_SNR_DB)


#: Sample rate of the telephone band a lossy channel goes through half the time, Hz.
PHONE_RATE = 8000


def codec_channel(audio: np.ndarray, rng: np.random.Generator, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """``audio`` through a random lossy codec of :data:`navir_avsr.media.codec.CODECS` at a random bit-rate in
    its range, and half the time through the :data:`PHONE_RATE` telephone band first; same length and timing."""
    from navir_avsr.media.codec import CODECS, round_trip
    from navir_avsr.media.io import resample

    name = sorted(CODECS)[int(rng.integers(len(CODECS)))]
    lo, hi = CODECS[name][3]
    x = np.asarray(audio, dtype=np.float32)
    if rng.random() < 0.5:
        x = resample(resample(x, sample_rate, PHONE_RATE), PHONE_RATE, sample_rate)[:audio.size]
        x = np.pad(x, (0, audio.size - x.size))
    return round_trip(x, sample_rate, name, int(rng.integers(lo, hi + 1)))


class NoiseBank:
    """Precomputed noise draws of one source (or a mixture) and split; ``segment`` crops one at random.

    Args:
        spec: noise spec for :func:`navir_avsr.speech.noise.noise_source`, or
            several joined by commas (``"machinery,babble,white,pink"``): the
            bank then holds an equal share of draws of each.
        split: ``train`` (augmentation) or ``test``.
        count, seconds: bank size.
        seed: which draws.
    """

    def __init__(self, spec: str, split: str = "train", count: int = 256, seconds: float = 6.0,
                 sample_rate: int = SAMPLE_RATE, seed: int = 0):
        from navir_avsr.speech.noise import noise_source

        specs = [s.strip() for s in str(spec).split(",") if s.strip()]
        if not specs:
            raise ValueError(f"empty noise spec {spec!r}")
        sources = [noise_source(s, split) for s in specs]
        self.name = "+".join(src.name for src in sources)
        self.sample_rate = sample_rate
        n = int(seconds * sample_rate)
        rng = np.random.default_rng([seed, 0x4E01])
        self.bank = np.stack([sources[i % len(sources)].sample(n, sample_rate, rng).astype(np.float32)
                              for i in range(count)])

    def segment(self, n: int, rng: np.random.Generator) -> np.ndarray:
        row = self.bank[rng.integers(len(self.bank))]
        if n >= row.size:
            return np.resize(row, n)
        start = int(rng.integers(0, row.size - n + 1))
        return row[start:start + n]


class RoomBank:
    """Precomputed room impulse responses (train seed family), RT60 uniform in :data:`ROOM_RT60`.

    Args:
        count: responses in the bank (about 50 ms each to compute).
        seed: which rooms.
    """

    def __init__(self, count: int = 96, sample_rate: int = SAMPLE_RATE, seed: int = 0):
        from navir_avsr.speech.room import room_impulse_response

        rng = np.random.default_rng([seed, 0x700])
        self.rirs = [room_impulse_response(float(rng.uniform(*ROOM_RT60)), rng, sample_rate, "train")
                     for _ in range(count)]

    def apply(self, audio: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        from navir_avsr.speech.room import reverberate

        return reverberate(audio, self.rirs[int(rng.integers(len(self.rirs)))])


def random_microphone(audio: np.ndarray, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
    """``audio`` through a random microphone response (see the module docstring); level kept."""
    import scipy.fft

    a = np.asarray(audio, dtype=np.float32)
    spec = scipy.fft.rfft(a.astype(np.float64))
    f = np.maximum(np.fft.rfftfreq(a.size, 1.0 / sample_rate), 20.0)
    octave = np.log2(f / 1000.0)
    gain = rng.uniform(-6.0, 6.0) * octave
    for _ in range(3):
        gain += rng.uniform(-9.0, 9.0) * np.exp(-0.5 * ((octave - rng.uniform(-3.0, 2.5)) / rng.uniform(0.2, 0.8)) ** 2)
    if rng.random() < 0.5:
        lo, hi = rng.uniform(80.0, 400.0), rng.uniform(2800.0, 7500.0)
        gain -= 24.0 * np.maximum(0.0, np.log2(lo / f)) + 24.0 * np.maximum(0.0, np.log2(f / hi))
    out = scipy.fft.irfft(spec * 10.0 ** (np.maximum(gain, -60.0) / 20.0), a.size)
    p_in, p_out = float(np.mean(a.astype(np.float64) ** 2)), float(np.mean(out ** 2))
    if p_out > 0:
        out *= math.sqrt(p_in / p_out)
    return out.astype(np.float32)


def camera_fault(frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One random camera fault of random strength (0.5-2x), or the lips frozen on one frame."""
    from navir_avsr.speech.camera import degrade

    choice = int(rng.integers(len(TRAINING_FAULTS) + 1))
    if choice == len(TRAINING_FAULTS):
        return degrade(frames, "frozen", rng)
    return degrade(frames, TRAINING_FAULTS[choice], rng, strength=float(rng.uniform(0.5, 2.0)))


def stretch_tempo(features, factor: float):
    """``features`` (a :class:`~navir_avsr.model.features.ClipFeatures`) spoken ``factor`` times faster.

    The log-mel is resampled along time (linear between bins) and the lip
    frames with it (nearest frame), then the windows are cut anew: tempo
    changes, pitch and formants do not, and the streams stay aligned.
    """
    from navir_avsr.model.features import assemble

    cfg = features.config
    if not factor > 0:
        raise ValueError(f"tempo factor must be positive, got {factor}")
    spec, frames = features.spec, features.frames
    if spec is not None:
        n = spec.shape[1]
        m = max(cfg.audio_window // 4, int(round(n / factor)))
        src = np.clip((np.arange(m) + 0.5) * (n / m) - 0.5, 0, n - 1)
        lo = np.floor(src).astype(int)
        hi = np.minimum(lo + 1, n - 1)
        w = (src - lo).astype(np.float32)
        spec = np.rint(spec[:, lo] * (1 - w) + spec[:, hi] * w).astype(np.uint8)
        n_frames = math.ceil(m / cfg.bins_per_frame)
    else:
        n_frames = max(1, int(round(frames.shape[0] / factor)))
    if frames is not None:
        T = frames.shape[0]
        idx = np.clip(np.floor((np.arange(n_frames) + 0.5) * (T / n_frames)).astype(int), 0, T - 1)
        frames = np.ascontiguousarray(frames[idx])
    return assemble(spec, frames, cfg)


def augment_clip(audio: np.ndarray, frames: np.ndarray, cfg, rng: np.random.Generator,
                 bank: NoiseBank | None, rooms: RoomBank | None = None,
                 sample_rate: int = SAMPLE_RATE) -> tuple[np.ndarray, np.ndarray, float | None]:
    """One augmented copy of a clean clip: (audio, frames, snr_db or None when clean).

    ``cfg`` is a :class:`navir_avsr.training.trainer.TrainConfig`; its probabilities say
    which steps of the module docstring run.
    """
    from navir_avsr.speech.noise import mix

    snr = None
    if rooms is not None and cfg.room_p > 0 and rng.random() < cfg.room_p:
        audio = rooms.apply(audio, rng)
    if bank is not None and cfg.noise_train == "noisy" and rng.random() < cfg.aug_ratio:
        snr = float(rng.choice(cfg.snrs_db))
        audio = mix(audio, bank.segment(audio.size, rng), snr)
    if cfg.mic_p > 0 and rng.random() < cfg.mic_p:
        audio = random_microphone(audio, sample_rate, rng)
    if cfg.codec_p > 0 and rng.random() < cfg.codec_p:
        audio = codec_channel(audio, rng, sample_rate)
    if cfg.video_fault_p > 0 and rng.random() < cfg.video_fault_p:
        frames = camera_fault(frames, rng)
    # one stream lost at most: the other must still carry the command
    loss = rng.random()
    if cfg.video_loss_p > 0 and loss < cfg.video_loss_p:
        frames = video_loss(frames, rng)
    elif cfg.audio_fault_p > 0 and loss < cfg.video_loss_p + cfg.audio_fault_p:
        audio = audio_fault(audio, rng, bank)
    if rng.random() < cfg.flip_p:
        frames = frames[:, :, ::-1]
    if cfg.geom_p > 0 and rng.random() < cfg.geom_p:
        frames = lip_appearance(frames, rng)
    if cfg.jitter_p > 0:
        T = frames.shape[0]
        idx = np.arange(T)
        hit = rng.random(T) < cfg.jitter_p
        idx[hit] = np.clip(idx[hit] + rng.choice([-1, 1], size=int(hit.sum())), 0, T - 1)
        frames = frames[idx]
    return audio, np.ascontiguousarray(frames), snr


def lip_appearance(frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One random affine warp, gamma and pixel noise applied to every frame of a clip (uint8 in, uint8 out)."""
    import cv2

    T, H, W = frames.shape
    sx, sy = rng.uniform(0.8, 1.2, 2)
    ang = np.deg2rad(rng.uniform(-6, 6))
    tx, ty = rng.uniform(-0.08, 0.08) * W, rng.uniform(-0.1, 0.1) * H
    c, s_ = np.cos(ang), np.sin(ang)
    A = np.array([[sx * c, -sy * s_], [sx * s_, sy * c]])
    centre = np.array([W / 2, H / 2])
    M = np.hstack([A, (centre - A @ centre + [tx, ty])[:, None]]).astype(np.float32)
    out = np.stack([cv2.warpAffine(np.ascontiguousarray(f), M, (W, H), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REFLECT) for f in frames]).astype(np.float32)
    out = 255.0 * (out / 255.0) ** rng.uniform(0.7, 1.4)
    out += rng.normal(0, rng.uniform(0, 6), out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def warp_mel(spec: np.ndarray, alpha: float, fcfg=None) -> np.ndarray:
    """Vocal-tract-length warp of a (n_mels, n_bins) log-mel: band i reads the input at ``centre_i / alpha``.

    ``alpha > 1`` moves spectral features (formants) up in frequency, as a
    shorter vocal tract would; float32 out.
    """
    from navir_avsr.model.features import FeatureConfig, mel_centres

    centres = mel_centres(fcfg or FeatureConfig())
    n_mels = spec.shape[0]
    if centres.size != n_mels:
        raise ValueError(f"spectrogram has {n_mels} bands, the feature config {centres.size}")
    src = np.interp(centres / alpha, centres, np.arange(n_mels, dtype=np.float64))
    lo = np.floor(src).astype(int)
    hi = np.minimum(lo + 1, n_mels - 1)
    w = (src - lo).astype(np.float32)[:, None]
    x = spec.astype(np.float32)
    return (1 - w) * x[lo] + w * x[hi]


def spec_augment(spec: np.ndarray, rng: np.random.Generator, fcfg=None, warp: float = 0.12) -> np.ndarray:
    """One random :func:`warp_mel` (alpha in 1 -+ ``warp``) and SpecAugment masks of a uint8 log-mel (uint8 out)."""
    n_mels, n_bins = spec.shape
    out = warp_mel(spec, float(rng.uniform(1.0 - warp, 1.0 + warp)), fcfg)
    fill = float(out.mean())
    for _ in range(2):
        f = int(rng.integers(0, 11))
        f0 = int(rng.integers(0, n_mels - f + 1))
        out[f0:f0 + f] = fill
        t = int(rng.integers(0, min(7, n_bins) + 1))
        t0 = int(rng.integers(0, n_bins - t + 1))
        out[:, t0:t0 + t] = fill
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def augment_features(features, cfg, rng: np.random.Generator, fcfg=None):
    """The feature-level steps of the module docstring for one clip's features, as ``cfg`` asks.

    A tempo change (``cfg.tempo_p``, factor log-uniform in :data:`TEMPO_RANGE`), then the
    vocal-tract warp and masks of the log-mel (``cfg.spec_p``, warp range ``cfg.warp``).
    """
    from navir_avsr.model.features import with_spec

    f = features
    if cfg.tempo_p > 0 and rng.random() < cfg.tempo_p:
        f = stretch_tempo(f, float(np.exp(rng.uniform(*np.log(TEMPO_RANGE)))))
    if cfg.spec_p > 0 and f.spec is not None and rng.random() < cfg.spec_p:
        f = with_spec(f, spec_augment(f.spec, rng, fcfg, cfg.warp))
    return f
