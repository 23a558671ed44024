"""Noise: generators' character, train/test separation, file and UrbanSound8K loaders, SNR mixing."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from navir_avsr.media.clip import Clip
from navir_avsr.media.io import MediaError
from navir_avsr.speech.noise import (
    NOISE_CLASSES,
    PEAK,
    FileNoise,
    MachineryNoise,
    NoiseSource,
    ProceduralNoise,
    UrbanSound8K,
    add_noise,
    measure_snr_db,
    mix,
    mix_parts,
    noise_source,
)
from navir_avsr.speech.noise.analysis import character

SR = 16000


def speech_like(n: int = 3 * SR, level: float = 0.2, seed: int = 0) -> np.ndarray:
    """A voiced buzz with a 4 Hz syllable envelope and pauses: uneven like speech."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / SR
    voice = sum(np.sin(2 * np.pi * 120 * k * t + rng.uniform(0, 6)) / k for k in range(1, 20))
    env = np.clip(np.sin(2 * np.pi * 4 * t), 0, None) ** 2 * (t > 0.3) * (t < t[-1] - 0.3)
    return (level * voice * env / np.max(np.abs(voice)) + 1e-3 * rng.standard_normal(n)).astype(np.float32)


def write_tone(path: Path, freq: float, rate: int, seconds: float = 0.5, channels: int = 1,
               subtype: str = "PCM_16") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.arange(int(rate * seconds)) / rate
    x = 0.3 * np.sin(2 * np.pi * freq * t)
    sf.write(str(path), np.stack([x] * channels, axis=1) if channels > 1 else x, rate, subtype=subtype)


def dominant_hz(x: np.ndarray, rate: int = SR) -> float:
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    return float(np.fft.rfftfreq(x.size, 1 / rate)[np.argmax(spec)])


@pytest.fixture
def wav_folder(tmp_path: Path) -> Path:
    d = tmp_path / "hum"
    write_tone(d / "a.wav", 300, 16000)
    write_tone(d / "sub" / "b.WAV", 700, 48000, channels=2)  # nested, stereo, 48 kHz, upper-case suffix
    (d / "notes.txt").write_text("not audio")
    return d


# -- UrbanSound8K fixture, in the real layout ------------------------------------
# (fold, class, tone Hz, sample rate, channels): every file a distinct tone, so a
# draw's dominant frequency tells which file it came from.
US8K_ROWS = [
    (1, "air_conditioner", 440, 48000, 2),
    (1, "jackhammer", 550, 44100, 1),
    (1, "dog_bark", 660, 16000, 1),
    (2, "drilling", 770, 22050, 1),
    (2, "engine_idling", 880, 16000, 2),
    (3, "air_conditioner", 990, 8000, 1),
    (3, "siren", 1100, 16000, 1),
]
US8K_IDS = {"air_conditioner": 0, "dog_bark": 3, "drilling": 4, "engine_idling": 5, "jackhammer": 7, "siren": 8}


@pytest.fixture
def us8k(tmp_path: Path) -> Path:
    root = tmp_path / "UrbanSound8K"
    (root / "metadata").mkdir(parents=True)
    with open(root / "metadata" / "UrbanSound8K.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["slice_file_name", "fsID", "start", "end", "salience", "fold", "classID", "class"])
        for i, (fold, cls, hz, rate, ch) in enumerate(US8K_ROWS):
            name = f"{1000 + i}-{US8K_IDS[cls]}-0-0.wav"
            w.writerow([name, 1000 + i, 0.0, 0.5, 1, fold, US8K_IDS[cls], cls])
            write_tone(root / "audio" / f"fold{fold}" / name, hz, rate, channels=ch)
    return root


# -- mixing: SNR accuracy ----------------------------------------------------------
def all_sources(tmp_path: Path) -> list[NoiseSource]:
    write_tone(tmp_path / "f" / "n.wav", 500, 22050)
    return [ProceduralNoise(k) for k in NOISE_CLASSES] + [MachineryNoise("test"), FileNoise(tmp_path / "f")]


def test_snr_is_exact_over_whole_clip_for_every_source(tmp_path):
    speech = speech_like()
    rng = np.random.default_rng(1)
    for source in all_sources(tmp_path):
        noise = source.sample(speech.size, SR, rng)
        for snr in np.arange(-20, 20.1, 2.5):
            s_part, n_part = mix_parts(speech, noise, snr)
            assert abs(measure_snr_db(s_part, n_part) - snr) < 0.1, (source.name, snr)
            out = mix(speech, noise, snr)
            assert out.dtype == np.float32 and out.shape == speech.shape
            assert np.max(np.abs(out)) <= 1.0
            # The float32 result itself: speech part is a scaled copy of speech.
            k = float(np.dot(s_part, speech) / np.dot(speech.astype(float), speech))
            assert abs(measure_snr_db(k * speech, out - k * speech) - snr) < 0.1, (source.name, snr)


def test_snr_measured_naively_on_the_float32_mix():
    # Quiet enough that no headroom scaling happens: noise component is exactly mix - speech.
    speech = speech_like(level=0.05)
    noise = ProceduralNoise("drilling").sample(speech.size, SR, np.random.default_rng(3))
    for snr in (-20, -15, -10, -5, 0, 5, 10, 20):
        out = mix(speech, noise, snr)
        assert abs(measure_snr_db(speech, out.astype(np.float64) - speech) - snr) < 0.1


def test_short_noise_is_looped_and_long_noise_cropped():
    speech = speech_like()
    short = np.sin(2 * np.pi * 50 * np.arange(SR // 3) / SR)  # a third of a second
    s_part, n_part = mix_parts(speech, short, -5)
    assert n_part.size == speech.size
    assert abs(measure_snr_db(s_part, n_part) - (-5)) < 0.1
    np.testing.assert_allclose(n_part[: short.size], n_part[short.size : 2 * short.size])  # periodic: looped
    long = np.random.default_rng(0).standard_normal(speech.size * 2)
    s_part, n_part = mix_parts(speech, long, 3)
    assert abs(measure_snr_db(s_part, n_part) - 3) < 0.1


def test_headroom_scales_whole_mix_and_keeps_snr():
    speech = speech_like(level=0.9)
    noise = ProceduralNoise("jackhammer").sample(speech.size, SR, np.random.default_rng(0))
    s_part, n_part = mix_parts(speech, noise, -15)
    out = mix(speech, noise, -15)
    assert abs(np.max(np.abs(out)) - PEAK) < 1e-4  # scaled down to the peak, not clipped
    assert abs(measure_snr_db(s_part, n_part) - (-15)) < 0.1
    k = s_part / speech.astype(np.float64)
    assert np.ptp(k[np.abs(speech) > 1e-2]) < 1e-9 and k[np.abs(speech) > 1e-2][0] < 1.0


# -- mixing: bad input ------------------------------------------------------------
def test_infinite_and_nan_snr():
    speech, noise = speech_like(), np.random.default_rng(0).standard_normal(3 * SR)
    np.testing.assert_array_equal(mix(speech, noise, math.inf), speech)
    np.testing.assert_array_equal(mix(speech, noise, float("inf")), speech)
    for bad in (-math.inf, math.nan, "loud", None):
        with pytest.raises(ValueError, match="snr_db"):
            mix(speech, noise, bad)


def test_silent_and_non_finite_signals_raise_clearly():
    speech, noise = speech_like(), np.random.default_rng(0).standard_normal(3 * SR)
    with pytest.raises(ValueError, match="speech is silent"):
        mix(np.zeros(SR, np.float32), noise, 0)
    with pytest.raises(ValueError, match="noise is silent"):
        mix(speech, np.zeros(SR), 0)
    with pytest.raises(ValueError, match="noise is silent"):
        mix(speech, np.full(10, 1e-9), 0)  # tiny but non-zero: would need a 1e8 gain
    bad = speech.copy()
    bad[100] = np.nan
    with pytest.raises(ValueError, match="speech holds NaN"):
        mix(bad, noise, 0)
    bad_noise = noise.copy()
    bad_noise[5] = np.inf
    with pytest.raises(ValueError, match="noise holds NaN or infinite"):
        mix(speech, bad_noise, 0)
    with pytest.raises(ValueError, match="1-D"):
        mix(np.zeros((10, 2)), noise, 0)
    with pytest.raises(ValueError, match="1-D"):
        mix(np.zeros(0), noise, 0)


def _clip(audio: np.ndarray) -> Clip:
    return Clip(audio=audio, sample_rate=SR, frames=np.zeros((3, 4, 4), np.uint8), fps=25.0, sentence="go home")


def test_add_noise_records_noise_and_snr():
    clip = _clip(speech_like())
    rng = np.random.default_rng(7)
    noisy = add_noise(clip, ProceduralNoise("engine_idling"), -10, rng)
    assert noisy.noise == "engine_idling" and noisy.snr_db == -10
    assert noisy.audio.dtype == np.float32 and noisy.audio.shape == clip.audio.shape
    # Same rng seed, same noise: reconstruct the component and check its SNR.
    noise = ProceduralNoise("engine_idling").sample(clip.audio.size, SR, np.random.default_rng(7))
    np.testing.assert_array_equal(noisy.audio, mix(clip.audio, noise, -10))
    assert noisy.frames is clip.frames and noisy.sentence == clip.sentence


def test_add_noise_clean_cases_return_the_clip():
    clip, rng = _clip(speech_like()), np.random.default_rng(0)
    assert add_noise(clip, None, -5, rng) is clip
    assert add_noise(clip, ProceduralNoise("drilling"), None, rng) is clip
    assert add_noise(clip, ProceduralNoise("drilling"), math.inf, rng) is clip
    with pytest.raises(ValueError):
        add_noise(clip, ProceduralNoise("drilling"), math.nan, rng)


# -- procedural generators --------------------------------------------------------
@pytest.mark.parametrize("rate", [8000, 16000, 22050, 44100])
def test_sources_honour_the_contract(rate, tmp_path, us8k):
    sources = all_sources(tmp_path) + [UrbanSound8K(us8k, "train")]
    for source in sources:
        assert isinstance(source, NoiseSource) and isinstance(source.name, str)
        for n in (100, rate // 10, 2 * rate):
            x = source.sample(n, rate, np.random.default_rng(n))
            assert x.dtype == np.float32 and x.shape == (n,), source.name
            assert np.all(np.isfinite(x)) and np.sqrt(np.mean(x.astype(float) ** 2)) > 1e-3, source.name


def test_bad_requests_raise():
    src = ProceduralNoise("drilling")
    for n, rate in ((0, SR), (-5, SR), (1.5, SR), (100, 0), (100, 1000)):
        with pytest.raises(ValueError):
            src.sample(n, rate, np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown noise class 'hammer'"):
        ProceduralNoise("hammer")
    with pytest.raises(ValueError, match="split"):
        ProceduralNoise("drilling", "validation")


def test_reproducible_and_train_test_differ():
    for src_of in [lambda s: ProceduralNoise("jackhammer", s), lambda s: MachineryNoise(s)]:
        train, test = src_of("train"), src_of("test")
        a = train.sample(SR, SR, np.random.default_rng(42))
        np.testing.assert_array_equal(a, train.sample(SR, SR, np.random.default_rng(42)))
        np.testing.assert_array_equal(a, src_of("train").sample(SR, SR, np.random.default_rng(42)))
        b = test.sample(SR, SR, np.random.default_rng(42))
        np.testing.assert_array_equal(b, test.sample(SR, SR, np.random.default_rng(42)))
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.5  # same caller seed, different split: unrelated noise
        rng = np.random.default_rng(42)
        c, d = train.sample(SR, SR, rng), train.sample(SR, SR, rng)
        assert not np.array_equal(c, d)  # each draw a new realisation


def test_no_test_realisation_is_a_train_realisation():
    # Over many caller seeds, the test split never reproduces any train draw.
    train = {ProceduralNoise("drilling", "train").sample(64, SR, np.random.default_rng(s)).tobytes()
             for s in range(200)}
    test = {ProceduralNoise("drilling", "test").sample(64, SR, np.random.default_rng(s)).tobytes() for s in range(200)}
    assert len(train) == 200 and len(test) == 200 and not train & test


def test_machinery_draws_every_class():
    from navir_avsr.speech.noise.base import split_rng

    kinds = set()
    rng = np.random.default_rng(0)
    for _ in range(40):
        state = rng.bit_generator.state
        MachineryNoise("train").sample(SR // 10, SR, rng)
        probe = np.random.default_rng()
        probe.bit_generator.state = state
        kinds.add(int(split_rng("train", probe).integers(4)))
    assert kinds == {0, 1, 2, 3}
    assert MachineryNoise().name == "machinery"


def _characters(kind: str, split: str, count: int = 8) -> list[dict[str, float]]:
    src = ProceduralNoise(kind, split)
    return [character(src.sample(2 * SR, SR, np.random.default_rng(s)), SR) for s in range(count)]


def test_each_class_has_its_character():
    """Measured on 40 test draws at 16 and 44.1 kHz (bench/noise.py):

    jackhammer modulation 0.8-1.5 (others 0.001-0.22), pulse rate 10.4-19.5 Hz;
    engine low_fraction 0.99+ (others <= 0.86), centroid 68-176 Hz (others >= 434),
    firing rate 23.8-65.1 Hz (within 0.4 % of the generator's); drilling tonal 27-93 dB and
    flatness <= 0.037; air conditioner flatness 0.33-0.73 with tonal 15.7-23.8 dB
    (tone-free noise gives about 4 dB). Thresholds sit between with margin.
    """
    c = {k: _characters(k, "test") for k in NOISE_CLASSES}
    lo = lambda k, f: min(d[f] for d in c[k])  # noqa: E731
    hi = lambda k, f: max(d[f] for d in c[k])  # noqa: E731
    others = lambda k: [o for o in NOISE_CLASSES if o != k]  # noqa: E731
    # Jackhammer: strong 10-20 Hz envelope modulation, peaking at the blow rate.
    assert lo("jackhammer", "modulation") > 0.7
    assert all(hi(o, "modulation") < 0.5 for o in others("jackhammer"))
    assert all(9.5 <= d["pulse_rate_hz"] <= 21 for d in c["jackhammer"])
    # Engine idling: energy at low frequency.
    assert lo("engine_idling", "low_fraction") > 0.95
    assert all(hi(o, "low_fraction") < 0.92 for o in others("engine_idling"))
    assert hi("engine_idling", "centroid_hz") < 250
    assert all(lo(o, "centroid_hz") > 350 for o in others("engine_idling"))
    assert all(20 <= d["pulse_rate_hz"] <= 70 for d in c["engine_idling"])  # 700-1000 rpm, 4-8 cylinders
    # Drilling: harmonic whine, a strong tonal line, not broadband.
    assert lo("drilling", "tonal_db") > 24 and hi("drilling", "flatness") < 0.1
    # Air conditioner: broadband (flat) yet with tones well above a noise-only spectrum.
    assert lo("air_conditioner", "flatness") > 0.25 and lo("air_conditioner", "tonal_db") > 10
    assert hi("drilling", "flatness") < 0.25 and hi("engine_idling", "flatness") < 0.25
    # Sanity of the measures themselves: white noise is flat, untonal, unmodulated.
    white = character(np.random.default_rng(0).standard_normal(2 * SR), SR)
    assert white["flatness"] > 0.9 and white["tonal_db"] < 8 and white["modulation"] < 0.5


def test_drilling_pitch_sags_under_load():
    """Load changes move the whine: the STFT peak's 90th/10th percentile ratio
    was 1.13-1.33 over 20 six-second test draws (a steady motor gives 1.0)."""
    from scipy import signal

    src = ProceduralNoise("drilling", "test")
    for seed in range(6):
        x = src.sample(6 * SR, SR, np.random.default_rng(seed)).astype(np.float64)
        f, _, z = signal.stft(x, SR, nperseg=4096, noverlap=3072)
        sel = (f > 150) & (f < 3000)
        peak = f[sel][np.argmax(np.abs(z[sel]), axis=0)]
        assert np.percentile(peak, 90) / np.percentile(peak, 10) > 1.07, seed


def test_classes_are_separable_from_train_to_test():
    """A nearest-centroid classifier fitted on train draws names every test draw."""
    def vec(d):
        return [math.log(d["flatness"]), d["low_fraction"], d["tonal_db"] / 10, math.log(d["modulation"])]
    train = {k: np.array([vec(d) for d in _characters(k, "train", 6)]) for k in NOISE_CLASSES}
    scale = np.concatenate(list(train.values())).std(axis=0)
    centroids = {k: v.mean(axis=0) / scale for k, v in train.items()}
    for k in NOISE_CLASSES:
        for d in _characters(k, "test", 6):
            v = np.array(vec(d)) / scale
            assert min(centroids, key=lambda c: np.linalg.norm(v - centroids[c])) == k


# -- file noise -------------------------------------------------------------------
def test_file_noise_folder_recursive_stereo_resampled(wav_folder):
    src = FileNoise(wav_folder)
    assert src.name == "hum" and [f.name for f in src.files] == ["a.wav", "b.WAV"]
    seen = set()
    rng = np.random.default_rng(0)
    for _ in range(12):
        x = src.sample(SR, SR, rng)  # 1 s from 0.5 s files: looped
        seen.add(round(dominant_hz(x) / 10) * 10)
    assert seen == {300, 700}
    assert len(src.cache) == 2  # each file decoded once


def test_file_noise_decodes_each_file_once(wav_folder, monkeypatch):
    from navir_avsr.speech.noise import files

    calls = []
    real = files.read_audio
    monkeypatch.setattr(files, "read_audio", lambda p, sample_rate, **kw: calls.append(p) or real(p, sample_rate, **kw))
    src = FileNoise(wav_folder / "a.wav", name="mine")
    rng = np.random.default_rng(0)
    for _ in range(5):
        src.sample(1000, SR, rng)
    assert len(calls) == 1 and src.name == "mine"


def test_file_noise_excerpts_vary(tmp_path):
    sf.write(str(tmp_path / "n.wav"), np.random.default_rng(0).uniform(-0.5, 0.5, SR), SR)
    src = FileNoise(tmp_path / "n.wav")
    rng = np.random.default_rng(0)
    assert not np.array_equal(src.sample(400, SR, rng), src.sample(400, SR, rng))


def test_bad_noise_files(tmp_path):
    write_tone(tmp_path / "ok.wav", 300, SR)
    data = (tmp_path / "ok.wav").read_bytes()
    (tmp_path / "header.wav").write_bytes(data[:30])  # truncated inside the header
    (tmp_path / "junk.wav").write_bytes(b"this is not a wav file at all" * 10)
    sf.write(str(tmp_path / "silent.wav"), np.zeros(SR), SR)
    sf.write(str(tmp_path / "nan.wav"), np.array([0.1, np.nan, 0.2] * 100, np.float32), SR, subtype="FLOAT")
    for name, msg in (("header.wav", "unreadable"), ("junk.wav", "unreadable"), ("silent.wav", "silent"),
                      ("nan.wav", "NaN")):
        with pytest.raises(ValueError, match=msg) as err:  # NoiseError, when the source is built
            FileNoise(tmp_path / name)
        assert name in str(err.value)
    # A file spoiled after the source was built fails on its first draw.
    src = FileNoise(tmp_path / "ok.wav")
    sf.write(str(tmp_path / "ok.wav"), np.zeros(SR), SR)
    with pytest.raises(MediaError, match="silent") as err:
        src.sample(100, SR, np.random.default_rng(0))
    assert "ok.wav" in str(err.value)
    write_tone(tmp_path / "ok.wav", 300, SR)
    # Truncated inside the sample data: the samples present are used (documented).
    (tmp_path / "short.wav").write_bytes(data[: len(data) // 2])
    assert FileNoise(tmp_path / "short.wav").sample(SR, SR, np.random.default_rng(0)).shape == (SR,)
    with pytest.raises(ValueError, match="no such noise file"):
        FileNoise(tmp_path / "nope.wav")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no WAV files"):
        FileNoise(tmp_path / "empty")


# -- UrbanSound8K -----------------------------------------------------------------
def test_us8k_folds_and_classes(us8k):
    test, train = UrbanSound8K(us8k, "test"), UrbanSound8K(us8k, "train")
    assert all(f.parent.name == "fold1" for f in test.files) and len(test.files) == 2
    assert not any(f.parent.name == "fold1" for f in train.files) and len(train.files) == 3
    assert set(test.by_class) == {"air_conditioner", "jackhammer"}
    assert set(train.by_class) == {"air_conditioner", "drilling", "engine_idling"}
    # Draws: fold-1 tones only in test, never the non-machinery ones; stereo 48 kHz read right.
    test_hz = {round(dominant_hz(test.sample(SR, SR, np.random.default_rng(s)))) for s in range(16)}
    assert test_hz == {440, 550}
    train_hz = {round(dominant_hz(train.sample(SR, SR, np.random.default_rng(s)))) for s in range(24)}
    assert train_hz == {770, 880, 990}
    assert test.name == "urbansound8k"


def test_us8k_all_classes_option(us8k):
    src = UrbanSound8K(us8k, "test", classes=("dog_bark",))
    assert round(dominant_hz(src.sample(SR, SR, np.random.default_rng(0)))) == 660


def test_us8k_errors(us8k, tmp_path):
    with pytest.raises(ValueError, match="no metadata/UrbanSound8K.csv"):
        UrbanSound8K(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="no rows for split 'test'"):
        UrbanSound8K(us8k, "test", classes=("car_horn",))
    with pytest.raises(ValueError, match="unknown UrbanSound8K classes"):
        UrbanSound8K(us8k, "test", classes=("hammer",))
    next((us8k / "audio" / "fold2").glob("*.wav")).unlink()
    with pytest.raises(ValueError, match="1 audio files .* missing, e.g. .*fold2"):
        UrbanSound8K(us8k, "train")
    (us8k / "metadata" / "UrbanSound8K.csv").write_text("name,fold\nx.wav,1\n")
    with pytest.raises(ValueError, match="missing columns"):
        UrbanSound8K(us8k, "test")


# -- noise_source -----------------------------------------------------------------
def test_noise_source_resolves_names_and_paths(us8k, wav_folder):
    for k in NOISE_CLASSES:
        src = noise_source(k, "test")
        assert isinstance(src, ProceduralNoise) and src.name == k and src.split == "test"
    assert isinstance(noise_source("machinery"), MachineryNoise)
    src = noise_source(str(us8k), "test")
    assert isinstance(src, UrbanSound8K) and src.split == "test"
    assert isinstance(noise_source(str(wav_folder)), FileNoise)
    single = noise_source(str(wav_folder / "a.wav"))
    assert isinstance(single, FileNoise) and single.name == "a"
    assert isinstance(noise_source(wav_folder / "a.wav"), FileNoise)  # a Path works too


def test_noise_source_rejects_bad_specs(tmp_path):
    for spec in ("hammer", "", "Drilling", str(tmp_path / "missing.wav")):
        with pytest.raises(ValueError, match=r"air_conditioner.*machinery") as err:
            noise_source(spec)
        assert repr(spec) in str(err.value)
    (tmp_path / "junk.wav").write_bytes(b"garbage" * 20)
    with pytest.raises(ValueError, match="junk.wav.*unreadable"):
        noise_source(str(tmp_path / "junk.wav"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no WAV files"):
        noise_source(str(tmp_path / "empty"))
    with pytest.raises(ValueError, match="split"):
        noise_source("drilling", "dev")


# -- unusable noise files fail when the source is built ------------------------
def _unusable_files(tmp_path: Path) -> dict[str, str]:
    """Noise files no mix can use, by name, with a word the error must say."""
    sf.write(str(tmp_path / "zeros.wav"), np.zeros(SR), SR)
    sf.write(str(tmp_path / "nan.wav"), np.array([0.1, np.nan, 0.2] * 1000, np.float32), SR, subtype="FLOAT")
    sf.write(str(tmp_path / "inf.wav"), np.array([0.1, np.inf, 0.2] * 1000, np.float32), SR, subtype="FLOAT")
    sf.write(str(tmp_path / "blip.wav"), 0.3 * np.random.default_rng(0).standard_normal(40), SR)  # 2.5 ms
    return {"zeros.wav": "silent", "nan.wav": "NaN", "inf.wav": "NaN", "blip.wav": "too short"}


def test_an_unusable_noise_file_fails_when_the_source_is_built(tmp_path):
    import navir_avsr.speech.noise as noise
    from navir_avsr.errors import NavirError

    assert issubclass(noise.NoiseError, NavirError) and issubclass(noise.NoiseError, ValueError)
    for name, why in _unusable_files(tmp_path).items():
        for build in (lambda p: noise_source(str(p)), FileNoise):
            with pytest.raises(noise.NoiseError, match=why) as err:
                build(tmp_path / name)
            assert str(tmp_path / name) in str(err.value)
    good = tmp_path / "mixed"
    write_tone(good / "a.wav", 300, SR)
    (good / "z.wav").write_bytes((tmp_path / "zeros.wav").read_bytes())
    with pytest.raises(noise.NoiseError, match="z.wav.*silent"):  # one bad file of a folder is found too
        noise_source(str(good))


def test_cli_refuses_an_unusable_noise_file_before_any_work(tmp_path, capsys, no_work):
    from agents.cli import main

    files = _unusable_files(tmp_path)
    for name, why in files.items():
        assert main(["eval", "--modality", "oracle", "--episodes", "2", "--no-progress", "--snr-db", "-5",
                     "--noise", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err
        assert name in err and why in err, err
    out = tmp_path / "export"
    assert main(["corpus", "export", "--train-speakers", "3", "--unseen-speakers", "2", "--corpus-seed", "3",
                 "--cache", str(tmp_path / "cache"), "--count", "2", "--out", str(out), "--snr-db", "0",
                 "--noise", str(tmp_path / "zeros.wav")]) == 2
    err = capsys.readouterr().err
    assert "zeros.wav" in err and "silent" in err and "Traceback" not in err
    assert not out.exists() and no_work == []
