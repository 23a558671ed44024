"""Held-out accuracy of a recognizer fine-tuned on K clips per new speaker, against K (default 0, 5, 20, 50).

The new speakers are Festival voices (:mod:`navir_avsr.speech.festival`: the engine no
training recipe uses), one speaker per voice with a face of its own.  Their clips are
written as a recording session leaves them (``<speaker>/<name>.wav`` + ``.mp4`` lip video
+ ``.txt``) and read back through ``navir corpus import``
(:func:`navir_avsr.data.importer.import_folder`), the path a user's own recordings take; then
:func:`navir_avsr.training.finetune.finetune` runs once per K.  Every K scores the same ``--heldout``
clips per speaker (noise from the test seed family at ``--snr-db``), so the rows compare.

    python bench/finetune.py --model av --k 0,5,20,50 --heldout 30 --snr-db -10 --md docs/avsr/finetune.md

Prints JSON (one row per K, the model file's SHA-256, versions).  Clips are cached in
``--work`` (default ``$NAVIR_CACHE/bench_finetune/seed<seed>``), so a second run only trains.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from navir_avsr.data.corpus import CorpusSpec
from navir_avsr.lang.grammar import NAVIR  # noqa: E402
from navir_avsr.runtime.cache import default_cache_dir  # noqa: E402
from navir_avsr.speech.festival import FESTIVAL_VOICES, festival_voices_installed  # noqa: E402


def festival_speaker(voice: str, seed: int):
    """The stand-in new speaker of ``voice``: its Festival voice at its own tempo, a seeded face."""
    from navir_avsr.speech import Face, Speaker

    rng = np.random.default_rng([seed, FESTIVAL_VOICES.index(voice), 0xF17E])
    # Festival reads only the voice and the rate; the pitch fields are espeak's mid-scale, unused.
    return Speaker(id=f"festival-{voice}", accent="en-us", variant=voice, pitch=50, rate=175, pitch_range=50,
                   face=Face.random(rng), engine="festival")


def write_session(raw: Path, voices: Sequence[str], per_speaker: int, seed: int, *, progress: bool = True) -> int:
    """Synthesize ``per_speaker`` sentences per voice into ``raw`` in the recording layout; returns clips made now."""
    from tqdm.auto import tqdm

    from navir_avsr.media.clip import atomic_write
    from navir_avsr.speech import speak

    spec = CorpusSpec()
    todo = []
    for voice in voices:
        speaker = festival_speaker(voice, seed)
        order = np.random.default_rng([seed, FESTIVAL_VOICES.index(voice)]).permutation(len(NAVIR.sentences))
        for n, idx in enumerate(order[:per_speaker]):
            folder, name = raw / speaker.id, f"{speaker.id}-{n:03d}"
            if not (folder / f"{name}.txt").is_file():
                todo.append((speaker, folder, name, NAVIR.sentences[int(idx)], seed * 1000 + n))
    for speaker, folder, name, sentence, clip_seed in tqdm(todo, desc="festival", unit="clip", disable=not progress):
        clip = speak(sentence, speaker, seed=clip_seed, sample_rate=spec.sample_rate, fps=spec.fps,
                     size=spec.frame_size)
        clip.save(folder, name)  # .wav, .mp4 (the lips), .align, .json
        atomic_write(folder / f"{name}.txt", lambda p: Path(p).write_text(sentence + "\n"))  # last: complete
    return len(todo)


def markdown(result: dict[str, Any]) -> str:
    cond = "clean" if result["snr_db"] is None else f"{result['noise']} {result['snr_db']:g} dB"
    lines = [f"| K clips per speaker | training clips | steps | held-out command accuracy ({cond}) | held-out WER |",
             "|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['k']} | {r['train_clips']} | {r['steps']} | {100 * r['command_accuracy']:.1f} % "
                     f"| {100 * r['wer']:.1f} % |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict:
    from navir_avsr.data.folder import FolderCorpus
    from navir_avsr.data.importer import import_folder
    from navir_avsr.runtime.versions import versions
    from navir_avsr.training.finetune import FinetuneConfig, finetune

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="av", help="shipped name or .pt (default av)")
    ap.add_argument("--k", default="0,5,20,50", help="clips per speaker to fine-tune on (default 0,5,20,50)")
    ap.add_argument("--heldout", type=int, default=30, help="held-out clips per speaker, the same for every K")
    ap.add_argument("--voices", default=",".join(FESTIVAL_VOICES), help="Festival voices, one new speaker each")
    ap.add_argument("--steps", type=int, default=100, help="optimizer steps per fine-tune (default 100)")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--noise-train", choices=("clean", "noisy"), default="noisy")
    ap.add_argument("--noise", default="machinery")
    ap.add_argument("--snr-db", type=float, default=-10.0, help="held-out test SNR (default -10; nan: clean)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--work", type=Path, default=None,
                    help="clip and run folder (default $NAVIR_CACHE/bench_finetune/seed<S>)")
    ap.add_argument("--md", type=Path, default=None, help="also write the table (Markdown) here")
    args = ap.parse_args(argv)
    ks = sorted({int(k) for k in args.k.split(",") if k.strip()})
    voices = [v.strip() for v in args.voices.split(",") if v.strip()]
    missing = sorted(set(voices) - set(festival_voices_installed()))
    if missing:
        ap.error(f"festival voices not installed: {missing} (apt-get install festival festvox-kdlpc16k "
                 f"festvox-kallpc16k festvox-us-slt-hts)")
    snr = None if np.isnan(args.snr_db) else args.snr_db
    work = args.work or default_cache_dir() / "bench_finetune" / f"seed{args.seed}"
    t0 = time.perf_counter()
    made = write_session(work / "raw", voices, max(ks) + args.heldout, args.seed)
    report = import_folder(work / "raw", work / "corpus", progress=False)
    if report.rejected:
        raise SystemExit(f"import rejected {len(report.rejected)} clips, e.g. {report.rejected[0]}")
    corpus = FolderCorpus(work / "corpus")
    prep_s = time.perf_counter() - t0
    rows, digest = [], None
    for k in ks:
        cfg = FinetuneConfig(model=args.model, out=str(work / f"run_k{k}"), clips_per_speaker=k,
                             heldout_per_speaker=args.heldout, steps=args.steps, lr=args.lr,
                             noise_train=args.noise_train, noise=args.noise, eval_snr_db=snr, seed=args.seed,
                             threads=args.threads)
        r = finetune(cfg, corpus, log=lambda m: print(m, file=sys.stderr, flush=True))
        digest = r["model_sha256"]
        rows.append({"k": k, "train_clips": r["train_clips"], "steps": r["steps"], "heldout_clips": r["heldout_clips"],
                     "command_accuracy": r["after"]["command_accuracy"], "wer": r["after"]["wer"],
                     "before_command_accuracy": r["before"]["command_accuracy"], "before_wer": r["before"]["wer"],
                     "wall_s": r["wall_s"]})
    result = {"model": args.model, "model_sha256": digest,
              "speakers": [festival_speaker(v, args.seed).id for v in voices],
              "heldout_per_speaker": args.heldout, "snr_db": snr, "noise": args.noise, "steps": args.steps,
              "lr": args.lr, "noise_train": args.noise_train, "seed": args.seed, "rows": rows,
              "clips_synthesised_now": made, "prepare_s": round(prep_s, 1), "versions": versions(),
              "command": " ".join(["python", "bench/finetune.py", *(sys.argv[1:] if argv is None else argv)])}
    if args.md:
        args.md.parent.mkdir(parents=True, exist_ok=True)
        args.md.write_text(markdown(result) + "\n")
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
