"""espeak-ng through ctypes: engine timings, word spans, every word, the letter 'a', missing library."""

import numpy as np
import pytest

from navir_avsr.lang.grammar import GRID, VOCABULARY
from navir_avsr.speech import tts
from navir_avsr.speech.tts import EspeakError, speakable, synthesize


def test_timings_match_audio_length():
    u = synthesize("relocate the yellow cube into the battery", "en-gb-scotland+m3", rate=170, pitch=50)
    assert u.sample_rate == 22050 and u.audio.dtype == np.float32
    assert u.phonemes[-1].end == pytest.approx(u.duration, abs=1e-9)  # last event = end of audio
    # phones tile the speech: ordered, non-overlapping, non-empty
    for a, b in zip(u.phonemes, u.phonemes[1:]):
        assert a.start < a.end <= b.start + 1e-12
    assert [w.word for w in u.words] == "relocate the yellow cube into the battery".split()
    for a, b in zip(u.words, u.words[1:]):
        assert a.start <= a.end <= b.start
    assert 0.0 <= u.words[0].start < 0.05
    assert u.duration - 0.06 < u.words[-1].end <= u.duration
    # speech is there: the loudest 100 ms is far above the quietest
    frames = u.audio[: u.audio.size // 2205 * 2205].reshape(-1, 2205)
    level = np.sqrt((frames**2).mean(1))
    assert level.max() > 0.05 and level.min() < 0.5 * level.max()


def rms(x):
    return float(np.sqrt(np.mean(x.astype(np.float64) ** 2) + 1e-12))


def test_voiceless_stop_starts_at_its_closure():
    # "go to": the event of voiceless /t/ marks the burst after ~40 ms of closure
    # silence; the phone must start at the closure, so the mouth shuts in time.
    u = synthesize("go to the box", "en-us", rate=175, pitch=50)
    sr = u.sample_rate
    k = next(i for i, p in enumerate(u.phonemes) if p.symbol == "t")
    p = u.phonemes[k]
    burst = p.start + tts.STOP_CLOSURE_S
    assert u.phonemes[k - 1].end == p.start
    closure = u.audio[int(p.start * sr) + 50: int(burst * sr) - 50]
    before = u.audio[int((p.start - 0.03) * sr): int(p.start * sr)]
    assert rms(closure) < 0.1 * rms(before)  # silent closure, after the vowel
    assert rms(u.audio[int(burst * sr): int((burst + 0.03) * sr)]) > 3 * rms(closure)  # the burst


def test_voiced_stop_event_is_its_closure():
    # /b/ of "box": espeak's event is already the closure onset (a quiet voice bar follows).
    u = synthesize("go to the box", "en-us", rate=175, pitch=50)
    sr = u.sample_rate
    b = next(p for p in u.phonemes if p.symbol == "b")
    assert b.start == pytest.approx(u.words[-1].start, abs=0.005)
    bar = u.audio[int(b.start * sr) + 100: int((b.start + 0.035) * sr)]
    before = u.audio[int((b.start - 0.03) * sr): int(b.start * sr)]
    assert rms(bar) < 0.5 * rms(before)


# formant, Klatt, echo, breath noise (espeak's generator), speechPlayer (klatt 6: libc's rand())
@pytest.mark.parametrize("voice", ["en-us+m3", "en-gb+klatt5", "en-us+Marco", "en-us+sandro", "en-us+Reed"])
def test_same_input_same_samples_whatever_came_before(voice):
    # espeak keeps generator state between calls; tts restores it so output is repeatable.
    first = synthesize("spin the battery clockwise", voice, rate=190, pitch=54).audio
    for other in ("en-gb+f2", "en-us+klatt", "en-029+Marco"):
        synthesize("go home", other, rate=150, pitch=20)
        again = synthesize("spin the battery clockwise", voice, rate=190, pitch=54).audio
        assert np.array_equal(first, again), other
    assert tts.open_engine().deterministic


def test_same_clip_in_a_fresh_process():
    import hashlib
    import subprocess
    import sys

    from navir_avsr.speech import speak, speaker_pool

    code = (
        "import hashlib; from navir_avsr.speech import speak, speaker_pool; "
        "c = speak('grab the mouse', speaker_pool('train', 3)[2], seed=5); "
        "print(hashlib.sha1(c.audio.tobytes() + c.frames.tobytes()).hexdigest())"
    )
    synthesize("relocate the battery into the bin", "en-gb-scotland+f3", rate=200, pitch=70)  # some history here
    c = speak("grab the mouse", speaker_pool("train", 3)[2], seed=5)
    here = hashlib.sha1(c.audio.tobytes() + c.frames.tobytes()).hexdigest()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=__import__("pathlib").Path(__file__).resolve().parents[2])
    assert out.stdout.strip() == here


def test_noisy_voices_give_the_same_samples_in_a_process_started_later():
    # espeak_Initialize seeds the breath noise (f5, sandro) from time(NULL): babble talkers with a breath
    # variant differed in every process (issue 24).  speechPlayer (Reed, klatt 6) draws from libc's
    # rand(), which the history here has moved on.  The child sleeps so that its engine starts in a
    # later second than this process's did.
    import hashlib
    import subprocess
    import sys

    voices = ["en-gb-x-gbclan+f5", "en-us-nyc+sandro", "en-us+Reed"]
    code = (
        "import hashlib, time; time.sleep(1.1); from navir_avsr.speech.tts import synthesize; "
        f"[print(hashlib.sha1(synthesize('move the white ball into the bin', v, rate=185, pitch=60)"
        f".audio.tobytes()).hexdigest()) for v in {voices!r}]"
    )
    synthesize("go home", "en-us+Reed", rate=150, pitch=40)  # some history here
    here = [hashlib.sha1(synthesize("move the white ball into the bin", v, rate=185, pitch=60).audio.tobytes())
            .hexdigest() for v in reversed(voices)][::-1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=__import__("pathlib").Path(__file__).resolve().parents[2])
    assert dict(zip(voices, out.stdout.split())) == dict(zip(voices, here))


@pytest.mark.parametrize("voice", ["en-us+f2", "en-gb-x-rp+m1"])
def test_every_navir_word_synthesises(voice):
    for word in VOCABULARY:
        u = synthesize(word, voice, rate=175, pitch=50)
        assert len(u.words) == 1 and u.words[0].word == word
        assert u.words[0].end - u.words[0].start > 0.05, word
        assert any(not tts.is_pause(p.symbol) for p in u.phonemes), word


def test_grid_letters_are_letter_names():
    assert speakable("set blue at a one now") != "set blue at a one now"
    u = synthesize(speakable("set blue at a one now"), "en-us", rate=175, pitch=50)
    assert len(u.words) == 6
    a = u.words[3]
    phones = [p.symbol for p in u.phonemes if a.start <= p.start < a.end]
    assert any("eI" in s for s in phones), phones  # the letter name, not schwa
    for letter in GRID._slots[3]:
        w = synthesize(speakable(f"bin red by {letter} two please"), "en-gb", rate=175, pitch=50).words
        assert len(w) == 6 and w[3].end > w[3].start, letter


def test_unknown_voice_is_a_clear_error():
    with pytest.raises(EspeakError, match="no voice"):
        synthesize("go home", "xx-nowhere", rate=175, pitch=50)


def test_missing_library_gives_espeak_error(monkeypatch, tmp_path):
    import espeakng_loader

    monkeypatch.setattr(espeakng_loader, "get_library_path", lambda: str(tmp_path / "libespeak-ng.so"))
    with pytest.raises(EspeakError, match="library not found"):
        tts.open_engine(cached=False)


def test_missing_data_gives_espeak_error(monkeypatch, tmp_path):
    import espeakng_loader

    monkeypatch.setattr(espeakng_loader, "get_data_path", lambda: str(tmp_path))
    with pytest.raises(EspeakError, match="data folder"):
        tts.open_engine(cached=False)


def test_event_struct_layout():
    # espeak_EVENT of 1.52 on 64-bit: user_data at 24, the id union at 32, 40 bytes.
    assert tts._Event.user_data.offset == 24
    assert tts._Event.id.offset == 32
    assert __import__("ctypes").sizeof(tts._Event) == 40


def test_a_corpus_clip_does_not_depend_on_the_clip_spoken_before_it(tmp_path):
    # Found when a corpus built by Ray actors differed from a local build in 2 of 366 clips: the actors
    # took the clips in another order, and synthesize.c's wave_flag carried over from the previous clip.
    from navir_avsr.data.corpus import Corpus, CorpusSpec

    corpus = Corpus(CorpusSpec(train_speakers=1, unseen_speakers=1), cache_dir=tmp_path)
    items = {it.clip_id: it for it in corpus.all_items()}
    target = items["train-0-reach_the_green_cube"]
    alone = corpus.synthesise(target).audio
    for before in ("train-0-pick_up_the_blue_cube", "train-0-grab_the_green_cube", "train-0-go_home"):
        corpus.synthesise(items[before])
        assert np.array_equal(corpus.synthesise(target).audio, alone), before


def test_an_exception_raised_inside_the_synthesis_callback_reaches_the_caller(monkeypatch):
    # A signal handler (SIGTERM's Terminated, Ctrl-C) runs wherever Python code runs, which during synthesis
    # is espeak's callback; ctypes would print the exception and drop it, and the signal would be lost.
    engine = tts.open_engine()
    first = synthesize("grab the mouse", "en-us+m3", rate=180, pitch=50).audio
    collect, calls = engine._collect, []

    def interrupted(*args):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return collect(*args)

    monkeypatch.setattr(engine, "_collect", interrupted)
    with pytest.raises(KeyboardInterrupt):
        synthesize("grab the mouse", "en-us+m3", rate=180, pitch=50)
    monkeypatch.setattr(engine, "_collect", collect)
    assert np.array_equal(synthesize("grab the mouse", "en-us+m3", rate=180, pitch=50).audio, first)


_SYNTHESIS_LOOP = """
import sys
from navir_avsr.runtime.workers import Terminated, exit_on_sigterm
from navir_avsr.speech.tts import synthesize
synthesize("warm up", "en-us", rate=175, pitch=50)
print("ready", flush=True)
try:
    with exit_on_sigterm():
        while True:
            synthesize("pick up the blue cube", "en-gb+klatt5", rate=190, pitch=50)
except Terminated:
    sys.exit(143)
"""


@pytest.mark.slow
@pytest.mark.skipif(__import__("os").name != "posix", reason="POSIX signals")
def test_sigterm_during_synthesis_is_never_lost():
    # Python runs a handler at the next Python code, which mid-synthesis is espeak's ctypes callback; an
    # exception raised there was dropped, and the process ran on (41 of 60 SIGTERMs before tts held them).
    import random
    import signal
    import subprocess
    import sys
    import time

    rng = random.Random(3)
    for _ in range(10):
        proc = subprocess.Popen([sys.executable, "-c", _SYNTHESIS_LOOP], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.02, 0.3))
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            pytest.fail(f"SIGTERM was lost: {proc.stderr.read()[-800:]}")
        assert rc == 143, proc.stderr.read()[-800:]
