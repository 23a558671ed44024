"""espeak-ng speech synthesis through ctypes, with the engine's own phoneme and word timings.

The shared library and its data folder come from the PyPI package
``espeakng-loader`` (libespeak-ng 1.52), so nothing outside pip is needed.  The
engine runs in synchronous mode: ``espeak_Synth`` returns once the whole text
is spoken, having handed every block of samples, and the events that fall in
it, to our callback.  Phoneme (7) and word (1) events carry ``sample``, the
exact index into the output, so the timeline is the engine's, not an estimate.

libespeak-ng keeps global state (one voice, one callback, one set of
parameters), so it is loaded once per process and every synthesis holds a lock.
"""

from __future__ import annotations

import ctypes
import os
import signal
import struct
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from navir_avsr.media.clip import WordSpan

from .errors import SynthesisError

__all__ = [
    "EspeakError",
    "Phoneme",
    "Utterance",
    "synthesize",
    "speakable",
    "library_paths",
    "open_engine",
    "is_pause",
    "STOP_CONSONANTS",
    "STOP_CLOSURE_S",
]


class EspeakError(SynthesisError):
    """The espeak-ng library or its data is missing or unusable, or synthesis failed."""


@dataclass(frozen=True)
class Phoneme:
    """One phone of the engine's output: its espeak mnemonic (stress marks kept) and times in seconds."""

    symbol: str
    start: float
    end: float


@dataclass(frozen=True, eq=False)
class Utterance:
    """What :func:`synthesize` returns.

    Attributes:
        audio: float32 mono waveform in [-1, 1] at ``sample_rate`` (espeak's 22050 Hz).
        sample_rate: samples per second.
        phonemes: the phone timeline, in order, pauses (``_``...) included.
        words: one span per input word, in order.
    """

    audio: np.ndarray
    sample_rate: int
    phonemes: tuple[Phoneme, ...]
    words: tuple[WordSpan, ...]

    @property
    def duration(self) -> float:
        return self.audio.size / self.sample_rate


# --- the C interface (speak_lib.h of espeak-ng 1.52) ----------------------------
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_INITIALIZE_DONT_EXIT = 0x8000
_EVENT_LIST_TERMINATED = 0
_EVENT_WORD = 1
_EVENT_PHONEME = 7
_RATE, _PITCH, _RANGE, _WORDGAP = 1, 3, 4, 7
_CHARS_UTF8 = 1
_PHONEMES = 0x100  # allow [[phonemes]] inside the text (used to spell the letter "a")
_POS_CHARACTER = 1


class _EventId(ctypes.Union):
    # ``string`` is 8 bytes and ``name`` a pointer, so the union is 8 bytes wide
    # and 8-aligned on 64-bit targets; phoneme events fill ``string``.
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    # Layout of espeak_EVENT: 6 ints, then void* user_data at offset 24, the id
    # union at offset 32; 40 bytes in all on x86-64 / aarch64.
    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),  # 1-based character index into the text
        ("length", ctypes.c_int),  # characters of the word (word events)
        ("audio_position", ctypes.c_int),  # milliseconds
        ("sample", ctypes.c_int),  # exact sample index of the event
        ("user_data", ctypes.c_void_p),
        ("id", _EventId),
    ]


_SynthCallback = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event))

# espeak names a voice after its file in lang/: British English is the file "en".
_VOICE_ALIASES = {"en-gb": "en"}

#: Voiceless stops and affricates, whose phoneme event marks the release burst
#: (measured: 40-50 ms of digital silence before the event).  For the voiced
#: ones (b d g dZ) espeak puts the event at the closure onset, followed by a
#: ~50 ms voice bar, so they need no correction.
STOP_CONSONANTS = frozenset({"p", "t", "k", "tS", "t2", "t["})
#: How far before the burst the (silent) closure starts; docs/reference.md section 2 gives 30-50 ms.
STOP_CLOSURE_S = 0.04


def is_pause(symbol: str) -> bool:
    """True for espeak's pause and boundary symbols (``_``, ``_:``, ``_!``, ``;``...)."""
    s = symbol.lstrip("',")
    return not s or s[0] in "_;|"


def base_symbol(symbol: str) -> str:
    """The mnemonic without stress marks (``'eI`` -> ``eI``)."""
    return symbol.lstrip("',")


def library_paths() -> tuple[str, str]:
    """The shared library and data folder that ``espeakng-loader`` ships.

    Raises:
        EspeakError: the package is not installed, or a path it gives does not exist.
    """
    try:
        import espeakng_loader
    except ImportError as exc:
        raise EspeakError("espeak-ng is unavailable: the package 'espeakng-loader' is not installed "
                          "(pip install espeakng-loader)") from exc
    lib, data = str(espeakng_loader.get_library_path()), str(espeakng_loader.get_data_path())
    if not os.path.isfile(lib):
        raise EspeakError(f"espeak-ng library not found at {lib!r} (reinstall espeakng-loader)")
    if not os.path.isfile(os.path.join(data, "phontab")) or not os.path.isdir(os.path.join(data, "voices")):
        raise EspeakError(f"espeak-ng data folder {data!r} is missing or incomplete "
                          "(no phontab/voices; reinstall espeakng-loader)")
    return lib, data


# --- reproducible synthesis -----------------------------------------------------------
# libespeak-ng's wave generator keeps running state in file-static variables
# across calls (flutter index, glottal phase, pitch-cycle counters, the echo
# buffer, the noise generator), so the same text spoken twice gives slightly
# different samples and lengths, depending on what was said before.  Nothing
# in the API resets them.  They are plain integers and arrays, so we find them
# in the library's ELF symbol table, keep their values from just after
# initialisation and write those back before every synthesis: the output then
# depends only on (text, voice, parameters).  Voice-dependent settings are not
# among them; espeak_SetVoiceByName sets those afterwards.  synthesize.c's
# wave_flag (a function-static flag of the frame generator) was missed at first:
# 24 of 549 corpus clips then changed with the order they were spoken in.
#
# Two random generators are not plain state to restore:
# * espeak_rand_state (common.c), the breath noise of the variants with a
#   ``breath`` line (sandro, f1-f5 ...) and the Klatt noise: espeak_Initialize
#   seeds it from time(NULL), so the snapshot held a different value in every
#   process started in another second, and babble and corpus clips of those
#   voices differed between runs (the snapshot below still restores it, for
#   builds without the call).  espeak_ng_SetRandSeed sets it before every synthesis.
# * libc's rand(), which speechPlayer (the ``klatt 6`` variants: Reed, mike2,
#   benjamin ...) draws its noise from.  It lives in libc, shared with anything
#   else in the process, and carried over from clip to clip; srand() before
#   every synthesis puts it back.
# The seed both generators get before each synthesis (any constant; changing it changes those voices).
_RAND_SEED = 1
_GENERATOR_STATE: tuple[tuple[str | None, str], ...] = tuple(
    ("wavegen.c", n) for n in (
        "Flutter_ix", "wavephase", "phaseinc", "cycle_samples", "samplecount", "samplecount_start", "cycle_count",
        "agc", "h_switch_sign", "amplitude2", "maxh", "maxh2", "hswitch", "echo_complete",
    )
) + (("synthesize.c", "wave_flag"),) + tuple(
    (None, n) for n in ("echo_buf", "echo_head", "echo_tail", "espeak_rand_state")
) + tuple(
    # the Klatt generator (the +klatt* variants) keeps its own filter and noise memory
    ("klatt.c", n) for n in (
        "time_count", "nlast", "noise", "vwave", "vlast", "glotlast", "skew", "sample_count", "prev_fr",
    )
)


def _elf_symbols(path: str, objects: set[tuple[str | None, str]],
                 functions: set[str]) -> dict[tuple[str | None, str], list[tuple[int, int]]]:
    """Addresses and sizes of data objects and functions in an ELF64 little-endian .symtab.

    ``objects`` holds (source file, name) pairs; the file is None where any will
    do.  Names are compared without gcc's ``.NNNN`` suffix of function-static
    variables, so one key may match several objects (e.g. two ``vwave`` in
    klatt.c).  Functions come back under (None, name).  Returns {} for other
    formats and for stripped libraries.
    """
    with open(path, "rb") as f:
        data = f.read()
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        return {}
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    out: dict[tuple[str | None, str], list[tuple[int, int]]] = {}
    for sh_type, sh_offset, sh_size, sh_link in ((s[1], s[4], s[5], s[6]) for s in sections):
        if sh_type != 2:  # SHT_SYMTAB
            continue
        str_off = sections[sh_link][4]
        source = None
        for k in range(sh_size // 24):
            st_name, st_info, _, st_shndx, st_value, st_size = struct.unpack_from("<IBBHQQ", data, sh_offset + k * 24)
            kind = st_info & 0xF  # 1 object, 2 function, 4 file
            end = data.index(b"\0", str_off + st_name)
            name = data[str_off + st_name:end].decode("ascii", "replace")
            if kind == 4:  # the local symbols that follow belong to this source file
                source = name
                continue
            if st_shndx == 0:
                continue
            base_name = name.split(".")[0]
            if kind == 2 and name in functions:
                out.setdefault((None, name), []).append((st_value, st_size))
            elif kind == 1 and st_size:
                for key in ((source, base_name), (None, base_name)):
                    if key in objects:
                        out.setdefault(key, []).append((st_value, st_size))
                        break
    return out


class _StateSnapshot:
    """The generators' running state, saved once and restored before each synthesis."""

    def __init__(self, lib: ctypes.CDLL, library_path: str):
        self.regions: list[tuple[int, bytes]] = []
        try:
            syms = _elf_symbols(library_path, set(_GENERATOR_STATE), {"espeak_Synth"})
        except (OSError, ValueError, IndexError, struct.error):
            syms = {}
        anchor = syms.pop((None, "espeak_Synth"), None)
        if anchor is None or len(syms) != len(_GENERATOR_STATE):
            return  # stripped or unfamiliar build: synthesis works, repeatability is not guaranteed
        # Symbol values are offsets from the load address; espeak_Synth pins that down.
        base = ctypes.cast(lib.espeak_Synth, ctypes.c_void_p).value - anchor[0][0]
        self.regions = [
            (base + value, ctypes.string_at(base + value, size)) for found in syms.values() for value, size in found
        ]

    @property
    def active(self) -> bool:
        return bool(self.regions)

    def restore(self) -> None:
        for address, saved in self.regions:
            ctypes.memmove(address, saved, len(saved))


_HELD_SIGNALS = (signal.SIGTERM, signal.SIGINT)


@contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGTERM and SIGINT off while espeak synthesises; their handlers run once it returns.

    Python runs a signal's handler in the main thread at the next Python code, which during a
    synthesis is espeak's ctypes callback: an exception the handler raises there (SIGTERM's
    ``Terminated``, Ctrl-C's ``KeyboardInterrupt``) is printed and dropped by ctypes, and the signal
    is lost (41 of 60 SIGTERMs sent to a synthesis loop were). Inside the block the handlers only
    record the signal; on leaving it the first one recorded is handed to its own handler (or, for
    the default action, sent again). Outside the main thread, which never runs handlers, this does
    nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    saved = {}
    for sig in _HELD_SIGNALS:
        handler = signal.getsignal(sig)
        if handler is not None:  # None: a handler set outside Python, which cannot be put back
            saved[sig] = handler
            signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
        if caught:
            sig = caught[0]
            handler = saved[sig]
            if callable(handler):
                handler(sig, None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), sig)


def _libc_srand() -> Callable[[int], None] | None:
    """The C library's ``srand`` (the one libespeak-ng links against), or None where it cannot be found."""
    try:
        srand = ctypes.CDLL(None).srand  # the process's own symbols: the libc every library shares
    except (OSError, AttributeError, TypeError):
        return None
    srand.argtypes = [ctypes.c_uint]
    srand.restype = None
    return srand


class _Engine:
    """One initialised libespeak-ng; use :func:`open_engine` for the process-wide instance."""

    def __init__(self, library_path: str, data_path: str):
        try:
            lib = ctypes.CDLL(library_path)
        except OSError as exc:
            raise EspeakError(f"cannot load espeak-ng library {library_path!r}: {exc}") from exc
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_SetSynthCallback.argtypes = [_SynthCallback]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetVoiceByName.restype = ctypes.c_int
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_SetParameter.restype = ctypes.c_int
        lib.espeak_Synth.argtypes = [
            ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int, ctypes.c_uint, ctypes.c_uint,
            ctypes.POINTER(ctypes.c_uint), ctypes.c_void_p,
        ]
        lib.espeak_Synth.restype = ctypes.c_int
        rate = lib.espeak_Initialize(
            _AUDIO_OUTPUT_SYNCHRONOUS, 0, data_path.encode(), _INITIALIZE_PHONEME_EVENTS | _INITIALIZE_DONT_EXIT
        )
        if rate <= 0:
            raise EspeakError(f"espeak_Initialize failed (code {rate}) with data folder {data_path!r}")
        self.lib = lib
        self.sample_rate = int(rate)
        self.state = _StateSnapshot(lib, library_path)
        # espeak-ng 1.52+; without it the noise generator keeps the clock seed of espeak_Initialize.
        self._seed_espeak = getattr(lib, "espeak_ng_SetRandSeed", None)
        if self._seed_espeak is not None:
            self._seed_espeak.argtypes = [ctypes.c_long]
            self._seed_espeak.restype = ctypes.c_int
        self._seed_libc = _libc_srand()
        #: True when every synthesis starts from the same generator state (same input, same samples).
        self.deterministic = self.state.active and self._seed_espeak is not None and self._seed_libc is not None
        self._chunks: list[np.ndarray] = []
        self._events: list[tuple[int, int, int, str]] = []
        self._pending: BaseException | None = None  # raised inside the callback, re-raised by run()
        # Keep a reference: ctypes frees the trampoline with the Python object.
        self._callback = _SynthCallback(self._on_synth)
        lib.espeak_SetSynthCallback(self._callback)

    def _on_synth(self, wav, n_samples, events) -> int:
        # An exception raised in here would be printed and dropped by ctypes: keep it, abort the
        # synthesis, and re-raise it in run(). (Signal handlers do not run in here: _signals_held.)
        try:
            return self._collect(wav, n_samples, events)
        except BaseException as exc:  # noqa: BLE001 - re-raised by run() once espeak_Synth returns
            self._pending = exc
            return 1  # 1 = abort

    def _collect(self, wav, n_samples, events) -> int:
        if n_samples > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n_samples,)).copy())
        i = 0
        while events[i].type != _EVENT_LIST_TERMINATED:
            ev = events[i]
            if ev.type == _EVENT_PHONEME:
                name = ev.id.string.decode("utf-8", "replace")  # c_char array stops at NUL
                self._events.append((_EVENT_PHONEME, ev.sample, ev.text_position, name))
            elif ev.type == _EVENT_WORD:
                self._events.append((_EVENT_WORD, ev.sample, ev.text_position, ""))
            i += 1
        return 0  # 0 = go on synthesising

    def run(self, text: str, voice: str, rate: int, pitch: int, pitch_range: int) -> tuple[np.ndarray, list]:
        """Speak ``text``; return int16 samples and the raw (type, sample, text_position, name) events."""
        language, _, variant = voice.partition("+")
        name = _VOICE_ALIASES.get(language.lower(), language) + (f"+{variant}" if variant else "")
        self.state.restore()
        if self._seed_espeak is not None:
            self._seed_espeak(_RAND_SEED)
        if self._seed_libc is not None:
            self._seed_libc(_RAND_SEED)
        if self.lib.espeak_SetVoiceByName(name.encode()) != 0:
            raise EspeakError(f"espeak-ng has no voice {voice!r}")
        for param, value in ((_RATE, rate), (_PITCH, pitch), (_RANGE, pitch_range), (_WORDGAP, 0)):
            self.lib.espeak_SetParameter(param, int(value), 0)
        self._chunks, self._events, self._pending = [], [], None
        data = text.encode("utf-8")
        buf = ctypes.create_string_buffer(data)
        with _signals_held():
            err = self.lib.espeak_Synth(buf, len(data) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8 | _PHONEMES, None, None)
        pending, self._pending = self._pending, None
        if pending is not None:
            raise pending
        if err != 0:
            raise EspeakError(f"espeak_Synth failed (code {err}) for {text!r}")
        audio = np.concatenate(self._chunks) if self._chunks else np.zeros(0, np.int16)
        return audio, self._events


_LOCK = threading.RLock()
_ENGINE: _Engine | None = None


def open_engine(*, cached: bool = True) -> _Engine:
    """The process-wide engine, loaded on first use (``cached=False`` loads afresh, for checks).

    Raises:
        EspeakError: the library or its data is missing or fails to initialise.
    """
    global _ENGINE
    with _LOCK:
        if not cached:
            return _Engine(*library_paths())
        # A forked worker keeps the parent's engine on purpose: initialising again
        # would snapshot a used generator state, and its clips would differ.
        if _ENGINE is None:
            _ENGINE = _Engine(*library_paths())
        return _ENGINE


# --- turning grammar sentences into text ------------------------------------------
# espeak reads a lone "a" as the article (and may merge it into the previous
# word with no word event of its own); the GRID letter is the letter name.  The
# phoneme form keeps each accent's own realisation of /eI/.
_LETTER_SPELLINGS = {"a": "[['eI]]"}


def speakable(sentence: str) -> str:
    """The text to give espeak for a grammar sentence, one token per grammar word.

    Single letters (GRID) are spelt so that espeak says the letter name.
    """
    return " ".join(_LETTER_SPELLINGS.get(w, w) for w in sentence.lower().split())


# --- synthesis -----------------------------------------------------------------------
def synthesize(text: str, voice: str, *, rate: int, pitch: int, pitch_range: int = 50) -> Utterance:
    """Speak ``text`` with an espeak-ng voice and return the audio with its timeline.

    Args:
        text: words separated by spaces (see :func:`speakable` for grammar sentences).
        voice: ``<language>[+<variant>]``, e.g. ``"en-gb-scotland+m3"``.
        rate: words per minute (espeak accepts 80-450).
        pitch: base pitch 0-99.
        pitch_range: pitch variation 0-99.

    Returns:
        the :class:`Utterance`; its word spans follow the whitespace-separated
        words of ``text`` one to one and are labelled with them.

    Raises:
        EspeakError: the engine is unavailable, the voice is unknown, or a word got no timing.
    """
    words = text.split()
    if not words:
        raise EspeakError("nothing to say: empty text")
    spoken = " ".join(words)
    with _LOCK:
        engine = open_engine()
        samples, events = engine.run(spoken, voice, rate, pitch, pitch_range)
        sr = engine.sample_rate
        if samples.size == 0:
            raise EspeakError(f"espeak-ng produced no audio for {text!r} with voice {voice!r}")
        phonemes, spans = _timeline(events, words, samples.size, sr, lambda w: _phone_count(engine, voice, w))
    audio = samples.astype(np.float32) / 32768.0
    return Utterance(audio=audio, sample_rate=sr, phonemes=phonemes, words=spans)


_PHONE_COUNTS: dict[tuple[str, str], int] = {}


def _phone_count(engine: _Engine, voice: str, word: str) -> int:
    """Phones in ``word`` said alone (cached); splits words that espeak merges."""
    key = (voice.split("+")[0], word)
    if key not in _PHONE_COUNTS:
        _, events = engine.run(word, voice, 175, 50, 50)
        _PHONE_COUNTS[key] = sum(1 for k, _, _, n in events if k == _EVENT_PHONEME and n and not is_pause(n))
    return _PHONE_COUNTS[key]


def _word_index(words: Sequence[str]) -> list[tuple[int, int]]:
    """1-based inclusive character ranges of the words in ``" ".join(words)``."""
    out, pos = [], 1
    for w in words:
        out.append((pos, pos + len(w) - 1))
        pos += len(w) + 1
    return out


def _timeline(
    events: list, words: Sequence[str], n_samples: int, sr: int, count_phones: Callable[[str], int]
) -> tuple[tuple[Phoneme, ...], tuple[WordSpan, ...]]:
    ranges = _word_index(words)

    def word_at(text_position: int) -> int:
        for i, (a, b) in enumerate(ranges):
            if a <= text_position <= b:
                return i
        return -1

    # Walk the events in order: a word event opens its word, phonemes after it belong to it.
    raw: list[tuple[str, int, int]] = []  # (symbol, sample, word index)
    word_start: dict[int, int] = {}
    current = -1
    for kind, sample, text_pos, name in events:
        sample = min(max(int(sample), 0), n_samples)
        if kind == _EVENT_WORD:
            i = word_at(text_pos)
            if i >= 0 and i not in word_start:
                word_start[i] = sample
                current = i
        elif name:
            raw.append((name, sample, current if not is_pause(name) else -1))
    if 0 not in word_start:
        raise EspeakError(f"espeak-ng gave no word event for {words[0]!r} in {' '.join(words)!r}")
    _split_merged(raw, word_start, words, count_phones)

    starts = [s for _, s, _ in raw] + [n_samples]
    begin = [float(s) for s in starts[:-1]]
    # Voiceless stops: the event is the burst; the lips close ~40 ms earlier.  Take the
    # closure from the previous phone, but never more than half of it.
    closure = STOP_CLOSURE_S * sr
    for k, (sym, s, _) in enumerate(raw):
        if base_symbol(sym) in STOP_CONSONANTS:
            floor = (begin[k - 1] + s) / 2 if k > 0 else 0.0
            begin[k] = max(s - closure, floor, 0.0)
    ends = begin[1:] + [float(n_samples)]
    phonemes: list[Phoneme] = []
    owner: list[int] = []
    for (sym, _, w), b, e in zip(raw, begin, ends):
        if e > b:  # zero-length markers carry no articulation
            phonemes.append(Phoneme(sym, b / sr, e / sr))
            owner.append(w)

    spans: list[WordSpan] = []
    for i, w in enumerate(words):
        own = [p for p, o in zip(phonemes, owner) if o == i]
        start = word_start[i] / sr
        if own:
            start = min(start, own[0].start)
            end = own[-1].end
        else:
            end = start
        spans.append(WordSpan(w, start, end))
    # Closures moved back may reach before the next word's event: keep spans ordered.
    for i in range(len(spans) - 1):
        if spans[i].end > spans[i + 1].start:
            spans[i] = WordSpan(spans[i].word, spans[i].start, max(spans[i].start, spans[i + 1].start))
    return tuple(phonemes), tuple(spans)


def _split_merged(raw: list, word_start: dict[int, int], words: Sequence[str],
                  count_phones: Callable[[str], int]) -> None:
    """Share out the phones of word groups that espeak speaks as one (e.g. "in the").

    espeak's dictionary joins some function-word pairs into one word with one
    event.  The phones stay in order, so each word takes as many as it has when
    said alone; the last word of the group takes the rest.
    """
    i = 0
    while i < len(words):
        j = i + 1
        while j < len(words) and j not in word_start:
            j += 1
        if j > i + 1:  # words i+1 .. j-1 have no event: they hide inside word i
            group = list(range(i, j))
            idx = [k for k, (_, _, w) in enumerate(raw) if w == i]
            counts = [max(1, count_phones(words[g])) for g in group]
            if len(idx) < len(group):
                raise EspeakError(f"espeak-ng merged {[words[g] for g in group]} into too few phones to split")
            pos = 0
            for n, g in enumerate(group):
                take = idx[pos:] if n == len(group) - 1 else idx[pos:pos + counts[n]]
                # leave at least one phone for each later word of the group
                take = take[: max(1, len(idx) - pos - (len(group) - 1 - n))] if n < len(group) - 1 else take
                for k in take:
                    sym, s, _ = raw[k]
                    raw[k] = (sym, s, g)
                if g != i:
                    word_start[g] = raw[take[0]][1]
                pos += len(take)
        i = j
