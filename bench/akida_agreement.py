"""navir's integer path against BrainChip's Akida engine: every layer, the decodes, the mapping (JSON).

For ``--count`` unseen-speaker clips of the corpus, with noise mixed as ``navir avsr
eval`` mixes it (same seed, same clips), the bench

1. runs each layer of the exported model on navir's integer path and, on the same
   integer input, as a one-layer Akida v1 model on the engine's software backend,
   and counts differing outputs per layer (logits layers: potentials against
   accumulators);
2. runs the whole recognizer on the engine (the four part models that
   ``navir avsr export-akida`` saves) and on the integer path, decodes both with
   the grammar-constrained beam search, and counts differing sentences and the
   command accuracy of each;
3. maps each part onto a virtual AKD1000 (minimal, default and ``hw_only``).

Needs the optional engine: ``pip install "navir[akida]"``.  Figures: docs/akida.md.

    python bench/akida_agreement.py --model av --count 200 --snr-db -10 --out docs/akida/agreement_av.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navir_avsr.data.corpus import Corpus, CorpusSpec  # noqa: E402
from navir_avsr.lang.grammar import parse  # noqa: E402
from navir_avsr.runtime.versions import versions  # noqa: E402
from navir_avsr.training.evaluate import sample_items  # noqa: E402


def _inputs(rec, clip) -> dict[str, np.ndarray]:
    from navir_avsr.model.nn.navir import model_inputs

    x, _ = model_inputs(rec.model, [rec.features_of(clip.audio, clip.sample_rate, clip.frames)])
    out = {k: v.numpy() for k, v in x.items()}
    for k in ("frames", "spec"):
        if k in out:
            out[k] = out[k].astype(np.uint8)
    return out


def run(model: str, count: int, snr_db: float | None, noise: str, seed: int, corpus_kw: dict,
        progress: bool = True) -> dict:
    from tqdm.auto import tqdm

    from navir_avsr.model.nn.akida_engine import (
        EngineNavir,
        LayerAgreement,
        compare_layers,
        export_model,
        map_part,
        single_layer_models,
    )
    from navir_avsr.model.nn.integer import IntegerNavir
    from navir_avsr.model.recognizer import Recognizer
    from navir_avsr.speech.noise import add_noise, noise_source

    rec = Recognizer.load(model, backend="integer")
    t0 = time.perf_counter()
    parts = export_model(rec.model, rec.features)
    integer = IntegerNavir.from_model(rec.model)
    engine = EngineNavir(parts)
    single = single_layer_models(parts)
    build_s = time.perf_counter() - t0
    corpus = Corpus(CorpusSpec(**corpus_kw))
    items = sample_items(corpus.items("unseen"), count, seed)
    source = noise_source(noise, "test") if snr_db is not None else None
    agreement = LayerAgreement()
    differing_sentences, max_logit_diff = [], 0.0
    correct = {"integer": 0, "akida": 0}
    t_int = t_eng = t_layers = 0.0
    for i, it in enumerate(tqdm(items, desc="akida", unit="clip", disable=not progress)):
        rng = np.random.default_rng([seed, i, 0xD0])  # navir avsr eval's draw for clip i
        clip = corpus.load(it)
        if source is not None:
            clip = add_noise(clip, source, snr_db, rng)
        x = _inputs(rec, clip)
        t = time.perf_counter()
        ours = integer(**x)
        t_int += time.perf_counter() - t
        t = time.perf_counter()
        theirs = engine(**x)
        t_eng += time.perf_counter() - t
        t = time.perf_counter()
        compare_layers(parts, x.get("frames"), x.get("frame_index"), x.get("spec"), agreement, single)
        t_layers += time.perf_counter() - t
        max_logit_diff = max(max_logit_diff, float(np.abs(ours - theirs).max()))
        d_ours, d_theirs = rec.decoder(rec.combine(ours)), rec.decoder(rec.combine(theirs))  # a fusion head: mixed
        truth = parse(it.sentence)
        correct["integer"] += int(d_ours.command == truth)
        correct["akida"] += int(d_theirs.command == truth)
        if d_ours.sentence != d_theirs.sentence:
            differing_sentences.append({"clip": it.clip_id, "integer": d_ours.sentence, "akida": d_theirs.sentence})
    mapping = [map_part(parts.models[p], p).to_dict() for p in parts.models]
    n = len(items)
    return {
        "model": rec.info(), "count": n, "snr_db": snr_db, "noise": noise if snr_db is not None else None,
        "seed": seed, "corpus": {"fingerprint": corpus.spec.fingerprint, **corpus_kw},
        "layers_differing": agreement.differing, "layers_compared": agreement.compared,
        "per_layer": agreement.to_dict()["layers"],
        "logits_max_abs_diff": max_logit_diff,
        "sentences_differing": len(differing_sentences), "differing": differing_sentences,
        "command_accuracy": {k: v / n for k, v in correct.items()},
        "mapping": mapping,
        "seconds": {"build": round(build_s, 2), "integer": round(t_int, 1), "akida": round(t_eng, 1),
                    "per_layer_check": round(t_layers, 1)},
        "versions": versions("navir_avsr", "akida", "torch", "numpy", "python"),
    }


def main(argv: list[str] | None = None) -> int:
    """Run the bench; 0, or 2 with one line on stderr when the engine is not installed (before any work)."""
    from navir_avsr.model.nn.akida_engine import AkidaUnavailable, require_akida

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="av", help="shipped name or QAT .pt (default av)")
    ap.add_argument("--count", type=int, default=200, help="unseen-speaker clips (default 200)")
    ap.add_argument("--snr-db", type=float, default=-10.0, help="noise SNR in dB (default -10)")
    ap.add_argument("--clean", action="store_true", help="no noise")
    ap.add_argument("--noise", default="machinery")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--voices", default="wide", help="corpus voices (default wide, the shipped models' corpus)")
    ap.add_argument("--train-speakers", type=int, default=400)
    ap.add_argument("--train-sentences", type=int, default=46)
    ap.add_argument("--out", type=Path, default=None, help="write the JSON here too")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        require_akida()
    except AkidaUnavailable as exc:
        print(f"akida_agreement: error: {exc}", file=sys.stderr)
        return 2
    corpus_kw = {"seed": 0, "train_speakers": args.train_speakers, "unseen_speakers": 8, "voices": args.voices,
                 "train_sentences": args.train_sentences}
    result = run(args.model, args.count, None if args.clean else args.snr_db, args.noise, args.seed, corpus_kw,
                 progress=not args.no_progress)
    text = json.dumps(result, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
