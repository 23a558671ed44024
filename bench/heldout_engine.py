"""Held-out synthesizer check: navir recognizers and pocketsphinx on Festival speech, JSON.

Training hears espeak-ng and flite only (``navir_avsr.speech.engines.TRAINING_ENGINES``);
Festival never enters it, so its voices measure the recognizer on speech of a
kind it never heard.  The bench

1. builds a test set: NAVIR sentences (all 183, or a seeded sample of
   ``--count``), each spoken by every Festival voice, at a rate that cycles
   through ``--rates`` (so every voice hears every rate about equally), each
   clip with its own seeded :class:`~navir_avsr.speech.Face` so the lips are
   rendered;
2. caches the clean clips under ``--out`` as ``<id>.wav`` (16-bit PCM) +
   ``<id>.npz`` (lip frames) + ``<id>.json`` (what the clip is; written last,
   so it marks a complete clip), and reads them back from there, so every
   recognizer scores the *same files*;
3. scores, per recognizer x condition x voice (and over all voices), command
   accuracy, WER (jiwer, pooled over the clips) and sentence accuracy.  Noise
   of a condition is the test family of ``noise_source`` mixed at an exact
   SNR, seeded per clip, so every recognizer hears the same noisy audio.

Recognizers: the navir models named by ``--model`` (shipped names or ``.pt``
paths) and, unless ``--no-pocketsphinx``, pocketsphinx 5 with its bundled
en-us acoustic model constrained by a JSGF grammar of the 183 sentences (a
strong conventional baseline with the same closed vocabulary).  Input a
recognizer refuses, and a pocketsphinx hypothesis that is empty or not a
NAVIR sentence, is scored wrong with every word deleted.

Caveat (see :mod:`navir_avsr.speech.festival`): flite's ``kal`` and ``slt``
voices, which training hears, share recordings with Festival's
``kal_diphone`` and ``cmu_us_slt_arctic_hts``; only ``ked_diphone`` is a
wholly unseen speaker, hence the figures per voice.

    python bench/heldout_engine.py --model audio --model av --model video \\
        --count 20 --conditions clean,machinery:-10,babble:-5
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navir_avsr.data.corpus import CorpusSpec
from navir_avsr.lang.grammar import NAVIR, Command, GrammarError, parse  # noqa: E402
from navir_avsr.runtime.cache import default_cache_dir  # noqa: E402
from navir_avsr.runtime.versions import versions  # noqa: E402
from navir_avsr.speech.festival import FESTIVAL_VOICES, festival_binary, festival_voices_installed  # noqa: E402
from navir_avsr.training.evaluate import sample_items, score  # noqa: E402

#: Speaking rates on espeak's scale (175 = each Festival voice's own tempo).
DEFAULT_RATES: tuple[int, ...] = (150, 175, 200)
DEFAULT_CONDITIONS = "clean,machinery:-10,babble:-5"
#: Name of the pocketsphinx recognizer in the results.
POCKETSPHINX = "pocketsphinx"
# Bumped whenever a clip's synthesis or file layout changes, so stale caches are redone.
_CLIP_FORMAT = 1


# -- the test set ------------------------------------------------------------------

@dataclass(frozen=True)
class HeldoutItem:
    """One clip of the held-out set: what is said, by which voice, how fast, with which face.

    Attributes:
        clip_id: file stem, unique for (sentence, voice, rate, seed).
        sentence: the NAVIR sentence spoken (the label; never shown to a recognizer).
        voice: a Festival voice of :data:`FESTIVAL_VOICES`.
        rate: words per minute on espeak's scale.
        seed: seeds the face and :func:`navir_avsr.speech.speak` (padding, noise floor, lips).
    """

    clip_id: str
    sentence: str
    voice: str
    rate: int
    seed: int

    def record(self) -> dict[str, Any]:
        """What the clip's ``.json`` sidecar holds; a cached clip is reused only if this matches."""
        spec = CorpusSpec()
        return {"format": _CLIP_FORMAT, "sentence": self.sentence, "voice": self.voice, "rate": self.rate,
                "seed": self.seed, "sample_rate": spec.sample_rate, "fps": spec.fps,
                "frame_size": list(spec.frame_size)}


def plan_items(voices: Sequence[str], rates: Sequence[int], *, count: int | None = None,
               sentences: Sequence[str] | None = None, seed: int = 0) -> list[HeldoutItem]:
    """The held-out clips: each chosen sentence spoken by every voice in ``voices``.

    Sentences are ``sentences`` if given (each validated against the NAVIR
    grammar), else a seeded sample of ``count`` NAVIR sentences (all 183 if
    None).  Sentence ``j`` is spoken by voice ``v`` at ``rates[(j + v) % len(rates)]``.
    Same arguments, same items, in the same order.

    Raises:
        GrammarError: a given sentence is not a NAVIR sentence.
        ValueError: no voices or rates, or an unknown voice.
    """
    if not voices or not rates:
        raise ValueError("need at least one voice and one rate")
    unknown = [v for v in voices if v not in FESTIVAL_VOICES]
    if unknown:
        raise ValueError(f"unknown festival voices {unknown}; expected some of {FESTIVAL_VOICES}")
    if sentences is not None:
        chosen = [" ".join(NAVIR.validate(s)) for s in sentences]
    else:
        chosen = sample_items(list(NAVIR.sentences), count, seed)
    items = []
    for j, sentence in enumerate(chosen):
        n = NAVIR.sentences.index(sentence)
        for v, voice in enumerate(voices):
            rate = int(rates[(j + v) % len(rates)])
            # The voice's index in FESTIVAL_VOICES, not in ``voices``: a clip's face
            # does not change when another voice is left out.
            clip_seed = int(np.random.SeedSequence([seed, n, FESTIVAL_VOICES.index(voice), rate]).generate_state(1)[0])
            items.append(HeldoutItem(f"{voice}-r{rate}-n{n:03d}-s{seed}", sentence, voice, rate, clip_seed))
    return items


def synthesize_item(item: HeldoutItem):
    """The clean :class:`~navir_avsr.media.Clip` of ``item`` (Festival voice, seeded face and lips).

    Raises:
        SynthesisError: festival or the voice is missing, or synthesis failed.
    """
    from navir_avsr.speech import Face, Speaker, speak

    spec = CorpusSpec()
    # Festival reads only the voice and the rate; pitch fields are the espeak mid-scale, unused.
    speaker = Speaker(id=f"festival-{item.voice}-{item.seed}", accent="en-us", variant=item.voice, pitch=50,
                      rate=item.rate, pitch_range=50, face=Face.random(np.random.default_rng(item.seed)),
                      engine="festival")
    return speak(item.sentence, speaker, seed=item.seed, sample_rate=spec.sample_rate, fps=spec.fps,
                 size=spec.frame_size)


def _paths(out: Path, item: HeldoutItem) -> dict[str, Path]:
    return {ext: out / f"{item.clip_id}.{ext}" for ext in ("wav", "npz", "json")}


def is_cached(out: Path, item: HeldoutItem) -> bool:
    """True if ``out`` holds ``item``'s three files and its sidecar describes exactly this item."""
    p = _paths(out, item)
    if not (p["json"].is_file() and p["wav"].is_file() and p["npz"].is_file()):
        return False
    try:
        return json.loads(p["json"].read_text()) == item.record()
    except ValueError:
        return False


def cache_items(items: Sequence[HeldoutItem], out: Path, *, progress: bool = False) -> dict[str, int]:
    """Synthesize every item not yet cached under ``out``; returns ``{"synthesized": n, "cached": m}``."""
    from tqdm.auto import tqdm

    out.mkdir(parents=True, exist_ok=True)
    done = 0
    for item in tqdm(items, desc="festival", unit="clip", disable=not progress):
        if is_cached(out, item):
            continue
        write_item(out, item, synthesize_item(item))
        done += 1
    return {"synthesized": done, "cached": len(items) - done}


def write_item(out: Path, item: HeldoutItem, clip) -> None:
    """Write ``clip`` (``item``'s synthesis) as ``<id>.wav``, ``<id>.npz`` and, last, ``<id>.json``."""
    from navir_avsr.media.clip import atomic_write
    from navir_avsr.media.io import write_wav

    p = _paths(out, item)
    atomic_write(p["wav"], lambda t: write_wav(t, clip.audio, clip.sample_rate))
    atomic_write(p["npz"], lambda t: _save_frames(t, clip.frames))
    # The sidecar goes last: its presence (and content) marks a complete clip.
    atomic_write(p["json"], lambda t: Path(t).write_text(json.dumps(item.record()) + "\n"))


def _save_frames(path: Path, frames: np.ndarray) -> None:
    with open(path, "wb") as f:  # a file object, so numpy adds no ".npz" to the temporary name
        np.savez_compressed(f, frames=frames)


def load_item(out: Path, item: HeldoutItem) -> tuple[np.ndarray, np.ndarray]:
    """``(audio, frames)`` of a cached item: float32 at the corpus rate, uint8 (T, H, W).

    Raises:
        FileNotFoundError: the item is not (or not exactly) cached under ``out``.
    """
    from navir_avsr.media.io import read_audio

    if not is_cached(out, item):
        raise FileNotFoundError(f"{item.clip_id} is not cached under {out} (or its sidecar describes another clip)")
    p = _paths(out, item)
    audio = read_audio(p["wav"], sample_rate=CorpusSpec().sample_rate)
    with np.load(p["npz"]) as z:
        frames = z["frames"]
    return audio, frames


# -- conditions ----------------------------------------------------------------------

@dataclass(frozen=True)
class Condition:
    """A listening condition: clean (``noise`` None) or a noise spec at an SNR in dB."""

    noise: str | None = None
    snr_db: float | None = None

    @property
    def name(self) -> str:
        return "clean" if self.noise is None else f"{self.noise}:{self.snr_db:g}"


def parse_conditions(text: str) -> list[Condition]:
    """``"clean,machinery:-10,babble:-5"`` -> conditions (noise specs as :func:`noise_source` takes them).

    Raises:
        ValueError: an empty list, a part that is neither ``clean`` nor ``NOISE:SNR``, a
            non-finite SNR, an unknown noise, or a condition given twice.
    """
    from navir_avsr.speech.noise import noise_source

    out: list[Condition] = []
    for part in (p.strip() for p in text.split(",")):
        if part == "clean":
            out.append(Condition())
            continue
        noise, sep, snr = part.rpartition(":")
        try:
            snr_db = float(snr)
        except ValueError:
            snr_db = math.nan
        if not sep or not noise or not math.isfinite(snr_db):
            raise ValueError(f"condition {part!r}: expected 'clean' or NOISE:SNR_DB such as 'machinery:-10'")
        noise_source(noise, "test")  # fails now, naming the choices, not after synthesis
        out.append(Condition(noise, snr_db))
    names = [c.name for c in out]
    if not out or len(set(names)) != len(names):
        raise ValueError(f"conditions {text!r}: give at least one, each once")
    return out


def noisy_audio(audio: np.ndarray, sample_rate: int, condition: Condition, source, index: int,
                seed: int) -> np.ndarray:
    """``audio`` under ``condition``: unchanged if clean, else noise from ``source`` at the exact SNR.

    The noise draw is seeded by (``seed``, ``index``) only, so two conditions
    with the same noise at different SNRs mix the same noise realisation.
    """
    from navir_avsr.speech.noise import mix

    if condition.noise is None:
        return audio
    rng = np.random.default_rng([seed, index, 0xD0])
    return mix(audio, source.sample(audio.size, sample_rate, rng), condition.snr_db)


# -- recognizers --------------------------------------------------------------------

@dataclass(frozen=True)
class SphinxResult:
    """pocketsphinx's answer: the hypothesis text ('' if none) and its Command (None if not NAVIR)."""

    sentence: str
    command: Command | None


def jsgf_grammar(sentences: Sequence[str], name: str = "navir") -> str:
    """A JSGF grammar whose public rule ``<command>`` accepts exactly ``sentences``.

    Raises:
        ValueError: no sentences, or a sentence with a character JSGF would read as syntax
            (anything but lower-case letters, digits and single spaces).
    """
    if not sentences:
        raise ValueError("a grammar needs at least one sentence")
    for s in sentences:
        words = s.split(" ")
        if not all(w.isalnum() and w.islower() or w.isdigit() for w in words):
            raise ValueError(f"not a plain sentence for JSGF: {s!r}")
    alternatives = "\n    | ".join(sentences)
    return f"#JSGF V1.0;\n\ngrammar {name};\n\npublic <command> =\n      {alternatives}\n    ;\n"


class PocketSphinx:
    """pocketsphinx 5 (bundled en-us acoustic model and dictionary) constrained to a JSGF grammar.

    ``recognize(audio, sample_rate, frames)`` has :class:`navir_avsr.Recognizer`'s
    signature; ``frames`` are ignored (audio only).
    """

    name = POCKETSPHINX

    def __init__(self, sentences: Sequence[str] = NAVIR.sentences, sample_rate: int | None = None):
        import pocketsphinx

        self.sample_rate = int(sample_rate or CorpusSpec().sample_rate)
        self.grammar = jsgf_grammar(sentences)
        # lm=None: no n-gram model; the grammar is the only search.
        self.decoder = pocketsphinx.Decoder(lm=None, samprate=self.sample_rate, loglevel="FATAL")
        self.decoder.add_jsgf_string("navir", self.grammar)
        self.decoder.activate_search("navir")

    def recognize(self, audio: np.ndarray, sample_rate: int, frames: np.ndarray | None = None) -> SphinxResult:
        """Decode one utterance (float audio in [-1, 1] at the decoder's rate)."""
        from navir_avsr.media.io import resample

        if int(sample_rate) != self.sample_rate:
            audio = resample(audio, int(sample_rate), self.sample_rate)
        pcm = (np.clip(np.asarray(audio, np.float64), -1.0, 1.0) * 32767.0).astype("<i2").tobytes()
        self.decoder.start_utt()
        self.decoder.process_raw(pcm, full_utt=True)
        self.decoder.end_utt()
        hyp = self.decoder.hyp()
        text = " ".join(hyp.hypstr.split()) if hyp is not None else ""
        try:
            command = parse(text) if text else None
        except GrammarError:
            command = None
        return SphinxResult(text, command)

    def info(self) -> dict[str, Any]:
        import importlib.metadata

        import pocketsphinx

        return {"name": POCKETSPHINX, "version": importlib.metadata.version("pocketsphinx"),
                "acoustic_model": str(Path(pocketsphinx.get_model_path()) / "en-us" / "en-us"),
                "grammar": "JSGF, one alternative per NAVIR sentence",
                "grammar_sha256": hashlib.sha256(self.grammar.encode()).hexdigest()}


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- scoring ------------------------------------------------------------------------

def recognize_one(recognizer, audio: np.ndarray, sample_rate: int, frames: np.ndarray) -> tuple[str, Command | None]:
    """``(sentence, command)``; ``("", None)`` when a navir recognizer refuses the input."""
    from navir_avsr.model.recognizer import RecognitionError

    try:
        r = recognizer.recognize(audio, sample_rate, frames)
    except RecognitionError:
        return "", None
    return r.sentence, r.command


def summarise(refs: Sequence[str], hyps: Sequence[str], commands: Sequence[Command | None]) -> dict[str, Any]:
    """n, command_accuracy, wer, sentence_accuracy and rejected (empty hypotheses) of aligned lists."""
    ok = [c is not None and c == parse(r) for r, c in zip(refs, commands)]
    s = score(refs, hyps, ok)
    return {"n": s.n, "command_accuracy": round(s.command_accuracy, 4), "wer": round(s.wer, 4),
            "sentence_accuracy": round(s.sentence_accuracy, 4), "rejected": sum(not h for h in hyps)}


def run_bench(items: Sequence[HeldoutItem], out: Path, recognizers: dict[str, Any], conditions: Sequence[Condition],
              *, seed: int = 0, progress: bool = False) -> tuple[dict, list[dict]]:
    """Score every recognizer on every cached item under every condition.

    Returns:
        ``(results, clips)``: ``results[model][condition][voice or "all"]`` is a
        :func:`summarise` dict; ``clips`` lists per clip its id, sentence, voice,
        rate and ``hyps[model][condition]``, in ``items`` order.
    """
    from tqdm.auto import tqdm

    from navir_avsr.speech.noise import noise_source

    sr = CorpusSpec().sample_rate
    sources = {c.name: noise_source(c.noise, "test") if c.noise else None for c in conditions}
    clips = [{"id": it.clip_id, "sentence": it.sentence, "voice": it.voice, "rate": it.rate,
              "hyps": {m: {} for m in recognizers}} for it in items]
    commands: dict[tuple[str, str, int], Command | None] = {}
    for i, item in enumerate(tqdm(items, desc="score", unit="clip", disable=not progress)):
        audio, frames = load_item(out, item)
        for c in conditions:
            heard = noisy_audio(audio, sr, c, sources[c.name], i, seed)
            for m, rec in recognizers.items():
                sentence, command = recognize_one(rec, heard, sr, frames)
                clips[i]["hyps"][m][c.name] = sentence
                commands[m, c.name, i] = command
    voices = list(dict.fromkeys(it.voice for it in items))
    results: dict = {}
    for m in recognizers:
        results[m] = {}
        for c in conditions:
            groups = {v: [i for i, it in enumerate(items) if it.voice == v] for v in voices}
            groups["all"] = list(range(len(items)))
            results[m][c.name] = {g: summarise([items[i].sentence for i in idx],
                                               [clips[i]["hyps"][m][c.name] for i in idx],
                                               [commands[m, c.name, i] for i in idx])
                                  for g, idx in groups.items()}
    return results, clips


# -- versions and the command line -------------------------------------------------

def festival_versions(voices: Sequence[str]) -> dict[str, Any]:
    """Festival's version line and, where dpkg knows them, its package versions."""
    out: dict[str, Any] = {"voices": list(voices)}
    try:
        out["festival"] = subprocess.run([festival_binary(), "--version"], capture_output=True, text=True,
                                         timeout=30, check=False).stdout.strip()
    except (OSError, subprocess.TimeoutExpired) as exc:
        out["festival"] = f"unknown ({exc})"
    if shutil.which("dpkg-query"):
        pkgs = ("festival", "festvox-kdlpc16k", "festvox-kallpc16k", "festvox-us-slt-hts")
        done = subprocess.run(["dpkg-query", "-W", *pkgs], capture_output=True, text=True, check=False)
        out["packages"] = dict(line.split("\t", 1) for line in done.stdout.splitlines() if "\t" in line)
    return out


def default_out(seed: int) -> Path:
    """``$NAVIR_CACHE/heldout_engine/seed<seed>`` (the clips of one seed share a folder)."""
    return default_cache_dir() / "heldout_engine" / f"seed{seed}"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", default=None,
                    help="navir model: shipped name (audio, av, video) or .pt path; repeatable (default: av)")
    ap.add_argument("--no-pocketsphinx", action="store_true", help="score the navir models only")
    ap.add_argument("--count", type=int, default=None,
                    help="sentences to sample (default: all 183); clips = count x voices")
    ap.add_argument("--sentence", action="append", default=None,
                    help="speak this NAVIR sentence (repeatable; overrides --count)")
    ap.add_argument("--voices", default=",".join(FESTIVAL_VOICES), help="comma-separated Festival voices")
    ap.add_argument("--rates", default=",".join(map(str, DEFAULT_RATES)), help="comma-separated wpm (espeak scale)")
    ap.add_argument("--conditions", default=DEFAULT_CONDITIONS, help="comma-separated: clean or NOISE:SNR_DB")
    ap.add_argument("--seed", type=int, default=0, help="seeds the sentence sample, faces, lips and noise")
    ap.add_argument("--out", type=Path, default=None,
                    help="clip cache folder (default $NAVIR_CACHE/heldout_engine/seed<seed>)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for the navir models")
    ap.add_argument("--per-clip", action="store_true", help="also print every clip's hypotheses")
    ap.add_argument("--progress", action="store_true", help="progress bars on stderr")
    return ap


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the bench, print its JSON object and return it (``argv`` as ``sys.argv[1:]``)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    voices = [v for v in args.voices.split(",") if v]
    installed = festival_voices_installed()
    missing = [v for v in voices if v not in installed]
    if missing:
        ap.error(f"festival voices not installed: {missing} (apt-get install festival festvox-kdlpc16k "
                 f"festvox-kallpc16k festvox-us-slt-hts)")
    try:
        rates = [int(r) for r in args.rates.split(",") if r]
        conditions = parse_conditions(args.conditions)
        items = plan_items(voices, rates, count=args.count, sentences=args.sentence, seed=args.seed)
    except ValueError as exc:  # GrammarError is a ValueError
        ap.error(str(exc))
    out = (args.out or default_out(args.seed)).expanduser()
    cache = cache_items(items, out, progress=args.progress)
    t_synth = time.perf_counter() - t0

    import torch

    from navir_avsr.model.recognizer import Recognizer

    torch.set_num_threads(args.threads)
    recognizers: dict[str, Any] = {}
    models: dict[str, Any] = {}
    for name in args.model or ["av"]:
        rec = Recognizer.load(name)
        recognizers[name] = rec
        models[name] = {**rec.info(), "sha256": file_sha256(rec.path)}
    if not args.no_pocketsphinx:
        ps = PocketSphinx()
        recognizers[POCKETSPHINX] = ps
        models[POCKETSPHINX] = ps.info()
        (out / "navir.jsgf").write_text(ps.grammar)  # the grammar decoded with, beside the clips
    results, clips = run_bench(items, out, recognizers, conditions, seed=args.seed, progress=args.progress)
    report = {
        "bench": "heldout_engine",
        "command": " ".join(["python", "bench/heldout_engine.py", *(argv if argv is not None else sys.argv[1:])]),
        "clips": {"n": len(items), "sentences": len(dict.fromkeys(it.sentence for it in items)),
                  "voices": voices, "rates": rates, "seed": args.seed, "out": str(out), **cache,
                  "per_voice": {v: sum(it.voice == v for it in items) for v in voices}},
        "conditions": [c.name for c in conditions],
        "results": results,
        "models": models,
        "versions": {**versions(), "festival": festival_versions(voices),
                     **({"pocketsphinx": models[POCKETSPHINX]["version"]} if POCKETSPHINX in models else {})},
        "seconds": {"synthesis": round(t_synth, 1), "total": round(time.perf_counter() - t0, 1)},
    }
    if args.per_clip:
        report["per_clip"] = clips
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
