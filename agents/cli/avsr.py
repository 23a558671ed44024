"""``navir avsr ...``: train, eval, report, recognize, energy, finetune and ship recognizers.

Heavy imports (torch, the model) happen inside the handlers so that
``navir --help`` stays fast.  Bad input raises :class:`agents.cli.args.UserError`
(printed without a traceback by the ``navir`` command).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from navir_avsr.media.spec import FPS, SAMPLE_RATE
from navir_avsr.model.features import FRAME_NORMS, SPEC_NORMS
from navir_avsr.model.shipped import BACKENDS
from navir_avsr.training.ship import CARD_CONDITIONS

from .args import (
    SubCommands,
    UserError,
    add_condition_args,
    add_corpus_args,
    check_noise,
    corpus_of,
    count,
    noise_help,
    positive_int,
    snr,
    snr_list,
    snr_values,
)

__all__ = ["add_commands", "main"]


def _load(model: str, threads: int | None = None, backend: str = "torch"):
    from navir_avsr.model.nn.akida_engine import AkidaUnavailable
    from navir_avsr.model.recognizer import ModelFileError, Recognizer

    try:
        return Recognizer.load(model, threads=threads, backend=backend)
    except (ModelFileError, AkidaUnavailable) as exc:
        raise UserError(str(exc)) from exc


def add_commands(sub: SubCommands) -> None:
    """Register ``avsr`` and its actions on the top-level ``navir`` parser."""
    avsr = sub.add_parser("avsr", help="train, evaluate and run the emulated-Akida audio-visual speech recognizer")
    asub = avsr.add_subparsers(dest="avsr_command", metavar="ACTION", required=True)

    t = asub.add_parser("train", help="CTC training (float, or QAT fine-tuning of a float checkpoint)")
    t.add_argument("--modality", choices=("audio", "video", "av"), default="av")
    t.add_argument("--noise-train", choices=("clean", "noisy"), default="noisy")
    t.add_argument("--qat", action="store_true", help="quantization-aware fine-tuning (hybrid 8/4/4 + 4/4/4) of --init")
    t.add_argument("--init", default=None, help="float checkpoint QAT starts from")
    t.add_argument("--aug-ratio", type=float, default=0.8, metavar="P",
                   help="with --noise-train noisy: share of clips mixed with noise (default 0.8, the paper's)")
    t.add_argument("--range-lr", type=float, default=0.0, metavar="LR",
                   help="with --qat: learn the activation ranges at this learning rate (default 0: keep the "
                        "calibrated ones)")
    t.add_argument("--sparsity", type=float, default=0.0, metavar="LAMBDA",
                   help="quantized runs (--qat, or --continue-from a QAT model): add LAMBDA x the firing rate "
                        "(straight-through at the threshold) to the loss, to make activations sparser (default 0: off)")
    t.add_argument("--distill-from", default=None, metavar="MODEL",
                   help="a teacher model (shipped name or .pt) whose per-window posteriors the run also learns "
                        "from, e.g. a wide float model; it must read the same features")
    t.add_argument("--distill-weight", type=float, default=0.0, metavar="W",
                   help="with --distill-from: weight of the distillation term (KL at --distill-temp)")
    t.add_argument("--distill-temp", type=float, default=2.0, metavar="T",
                   help="with --distill-from: temperature of both sides' posteriors (default 2)")
    t.add_argument("--sparsity-ramp", type=int, default=0, metavar="STEPS",
                   help="with --sparsity: raise its weight linearly from 0 over this many steps (default 0: full "
                        "weight from the start)")
    t.add_argument("--threshold-lr", type=float, default=0.0, metavar="LR",
                   help="quantized runs: learn the activation blocks' biases (the chip's thresholds) at this rate, "
                        "e.g. with --sparsity (default 0: with the weights at --lr)")
    t.add_argument("--continue-from", default=None, metavar="MODEL",
                   help="continue training one whole model file as it is (float or QAT; a shipped name or a .pt), "
                        "e.g. a longer float run after a first one")
    t.add_argument("--init-encoders", action="append", default=[], metavar="CHECKPOINT",
                   help="start a float run from the encoders of these float checkpoints (repeatable), "
                        "e.g. av from a video and an audio model")
    t.add_argument("--out", type=Path, required=True, help="run folder: last.pt, best.pt, log.jsonl")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if present")
    t.add_argument("--protocol", default="unseen", choices=("unseen", "overlapped"),
                   help="train on this protocol's train split (default unseen)")
    t.add_argument("--epochs", type=positive_int, default=6)
    t.add_argument("--epoch-clips", type=int, default=0, help="clips per epoch (default 0: all)")
    t.add_argument("--batch", type=positive_int, default=8)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--weight-decay", type=float, default=1e-4)
    t.add_argument("--warmup", type=int, default=100)
    t.add_argument("--val-count", type=int, default=96, help="held-out training-speaker clips for validation")
    t.add_argument("--max-clips", type=int, default=0, help="train on at most this many clips (smoke runs)")
    t.add_argument("--noise", default="machinery",
                   help="augmentation noise spec, or several joined by commas for an even mixture "
                        "(e.g. machinery,babble,white,pink; default machinery)")
    t.add_argument("--train-snrs", default=None, metavar="DB,DB,...", numbers=True,
                   help="SNRs drawn for noisy clips (default the paper's -15,-10,-5,0)")
    t.add_argument("--seed", type=int, default=0, help="order/augmentation seed")
    t.add_argument("--room-p", type=float, default=0.0, metavar="P",
                   help="probability of room reverberation (RT60 0.15-1.0 s, pyroomacoustics)")
    t.add_argument("--mic-p", type=float, default=0.0, metavar="P",
                   help="probability of a random microphone (EQ, spectral tilt, band limit)")
    t.add_argument("--tempo-p", type=float, default=0.0, metavar="P",
                   help="probability of a tempo change of 0.8-1.25x with pitch kept")
    t.add_argument("--video-fault-p", type=float, default=0.0, metavar="P",
                   help="av: probability of a camera fault (blur, occlusion, dropped frames, turned face, frozen lips)")
    t.add_argument("--codec-p", type=float, default=0.0, metavar="P",
                   help="probability of a lossy channel: AAC, MP3 or Opus at a low bit-rate, half the time after a "
                        "telephone band")
    t.add_argument("--chatter-p", type=float, default=0.0, metavar="P",
                   help="share of training clips that are chatter (sentences outside the commands, said by the "
                        "training voices), their other words the filler token, so the model learns to say a "
                        "sentence is not a command (the model gets the filler; default 0)")
    t.add_argument("--video-loss-p", type=float, default=0.0, metavar="P",
                   help="av: probability that the lips are lost (grey, black, noise, occluded, no face), for a "
                        "model that weighs its streams (--fusion)")
    t.add_argument("--audio-fault-p", type=float, default=0.0, metavar="P",
                   help="av: probability of a microphone fault (dead, clipped, drowned at -20 dB); never with a "
                        "lost video in one clip")
    t.add_argument("--fusion", action="store_true",
                   help="a new av model gets a fusion head: fused, audio-only and video-only heads and a gate that "
                        "weighs them per window (with --init-encoders, an audio or video model's head starts its "
                        "head)")
    t.add_argument("--spec-norm", choices=SPEC_NORMS, default="clip",
                   help="log-mel normalisation of a new model: clip (whole log-mel), band (per-band mean removed "
                        "first) or sliding (band means and scale from the last 3 s: features that stream); "
                        "default clip")
    t.add_argument("--frame-norm", choices=FRAME_NORMS, default="clip",
                   help="lip-frame normalisation of a new model: clip (over the clip) or sliding (each frame over "
                        "the last 3 s); default clip")
    t.add_argument("--warp", type=float, default=0.12, metavar="W",
                   help="with --spec-aug: vocal-tract warp factors in 1 -+ W (default 0.12)")
    t.add_argument("--spec-lifter", type=count, default=0, metavar="K",
                   help="keep K cepstral coefficients of each log-mel frame: the envelope without the pitch "
                        "harmonics (default 0: all)")
    t.add_argument("--geom-p", type=float, default=0.0,
                   help="probability of the lip-appearance augmentation (affine warp, gamma, noise; not in the paper)")
    t.add_argument("--spec-aug", type=float, default=0.0, metavar="P",
                   help="probability of the spectrogram augmentation (vocal-tract warp, masks; not in the paper)")
    t.add_argument("--alpha-spec", type=float, default=None,
                   help="spectrogram AkidaNet width multiplier (default: the model's, 0.25)")
    t.add_argument("--alpha-image", type=float, default=None,
                   help="lip-frame AkidaNet width multiplier (default: the model's, 0.25)")
    t.add_argument("--save-every", type=int, default=200, help="steps between mid-epoch checkpoints")
    t.add_argument("--threads", type=positive_int, default=2)
    t.add_argument("--no-progress", action="store_true")
    add_corpus_args(t, other_corpora=True)
    t.set_defaults(func=_cmd_train)

    e = asub.add_parser("eval", help="WER and command accuracy on a corpus split under noise (JSON)")
    e.add_argument("--model", default="av", help="shipped name (av, audio, video) or a .pt path")
    e.add_argument("--split", default="unseen", help="train, test, unseen, overlapped or all (default unseen)")
    e.add_argument("--protocol", default="unseen", choices=("unseen", "overlapped"))
    e.add_argument("--snr-db", type=snr, default=None, numbers=True,
                   help="noise SNR in dB, or 'clean' (default: clean)")
    e.add_argument("--noise", default="machinery", help=noise_help())
    add_condition_args(e, video_degrade=True)
    e.add_argument("--count", type=positive_int, default=None, help="clips (seeded sample; default all)")
    e.add_argument("--seed", type=int, default=0, help="clip sample and noise draws")
    e.add_argument("--threads", type=positive_int, default=None)
    e.add_argument("--backend", choices=BACKENDS, default="torch",
                   help="torch (fake-quant forward), integer (the exported Akida arithmetic; QAT models) or akida "
                        "(the same layers on BrainChip's engine; needs the akida extra)")
    e.add_argument("--json", action="store_true", help="print the full JSON (default: the same, indented)")
    e.add_argument("--no-progress", action="store_true")
    add_corpus_args(e, other_corpora=True)
    e.set_defaults(func=_cmd_eval)

    r = asub.add_parser("report", help="the paper's NAVIR table (Markdown) and accuracy-vs-SNR plot (PNG)")
    r.add_argument("--model", action="append", default=[], metavar="ROW/VARIANT=MODEL",
                   help="a model for one slot, e.g. av_noisy/qat=av or av_noisy/float=runs/av/last.pt; rows: "
                        "audio_clean audio_noisy video av_noisy av_clean; variants: float qat. Default: the shipped "
                        "models in the slots their cards name")
    r.add_argument("--out", type=Path, required=True, help="folder for report.md, results.json, snr_curves.png")
    r.add_argument("--count", type=positive_int, default=200, help="clips per cell (default 200)")
    r.add_argument("--noise", default="machinery", help=noise_help())
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--snrs", default="-20,-15,-10,-5,0,5,10", numbers=True,
                   help="comma list of the plot's SNRs in dB (default -20,-15,-10,-5,0,5,10)")
    r.add_argument("--threads", type=positive_int, default=None)
    r.add_argument("--no-conditions", action="store_true",
                   help="skip the fusion table (audio, video and av under babble, rooms and camera faults)")
    add_corpus_args(r, other_corpora=True)
    r.set_defaults(func=_cmd_report)

    g = asub.add_parser("recognize", help="decode a spoken command from a WAV (and an MP4 of the lips)")
    g.add_argument("wav", type=Path, nargs="?", default=None, help="audio file (as written by navir corpus export)")
    g.add_argument("--video", type=Path, default=None, help="lip video (MP4)")
    g.add_argument("--model", default=None,
                   help="shipped name or .pt path (default: av with both files, else audio/video)")
    g.add_argument("--json", action="store_true", help="print JSON")
    g.add_argument("--threads", type=positive_int, default=None)
    g.add_argument("--backend", choices=BACKENDS, default="torch")
    g.set_defaults(func=_cmd_recognize)

    n = asub.add_parser("energy", help="parameters, MACs, firing rate, E_ANN and E_SNN beside the paper's (Markdown)")
    n.add_argument("--model", action="append", default=[], help="shipped name or .pt (repeatable; default all shipped)")
    n.add_argument("--count", type=positive_int, default=32, help="real clips for the firing rate (default 32)")
    n.add_argument("--seconds", type=float, default=3.0, help="sentence length for the per-sentence counts (default 3)")
    n.add_argument("--json", action="store_true")
    add_corpus_args(n, other_corpora=True)
    n.set_defaults(func=_cmd_energy)

    _add_finetune(asub)
    _add_ship(asub)
    _add_export_akida(asub)


def _add_finetune(asub: SubCommands) -> None:
    """Register ``finetune`` on ``navir avsr``'s sub-parsers: adapt a model to a few new speakers."""
    f = asub.add_parser("finetune", help="adapt a model to new speakers with K clips each; held-out accuracy "
                                         "before and after")
    f.add_argument("--model", default="av", help="shipped name (av, audio, video) or a .pt path (default av)")
    f.add_argument("--corpus", required=True, metavar="SPEC",
                   help="the new speakers: a folder written by 'navir corpus import', or grid:ROOT")
    f.add_argument("--out", type=Path, required=True, help="run folder: last.pt (the adapted model), finetune.json")
    f.add_argument("--clips-per-speaker", type=count, default=20, metavar="K",
                   help="clips of each speaker trained on; the others are held out (default 20; 0: evaluate only)")
    f.add_argument("--heldout-per-speaker", type=positive_int, default=None, metavar="H",
                   help="hold out only this many clips of each speaker (default: all but the K), so runs with "
                        "different K score the same clips")
    f.add_argument("--split", default="all", help="corpus split the speakers' clips come from (default all)")
    f.add_argument("--steps", type=positive_int, default=100, help="optimizer steps (default 100)")
    f.add_argument("--lr", type=float, default=3e-4, help="peak learning rate (default 3e-4)")
    f.add_argument("--batch", type=positive_int, default=8)
    f.add_argument("--noise-train", choices=("clean", "noisy"), default="noisy",
                   help="machinery-noise augmentation while adapting (default noisy, as the shipped models)")
    f.add_argument("--noise", default="machinery", help="augmentation and evaluation noise (default machinery)")
    f.add_argument("--snr-db", type=snr, default=None, numbers=True,
                   help="SNR of the held-out evaluation in dB, or 'clean' (default: clean)")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--threads", type=positive_int, default=2)
    f.add_argument("--cache", type=Path, default=None, help="cache root for GRID crops")
    f.add_argument("--no-progress", action="store_true")
    f.set_defaults(func=_cmd_finetune)


def _add_ship(asub: SubCommands) -> None:
    """Register ``ship`` on ``navir avsr``'s sub-parsers: a checkpoint becomes a shipped model file + card."""
    default_snrs = ",".join("clean" if s is None else f"{s:g}" for s in CARD_CONDITIONS)
    s = asub.add_parser("ship", help="write a checkpoint as a shipped model (fp16 unless QAT) and its card, with "
                                     "metrics measured on the shipped file (JSON)")
    s.add_argument("checkpoint", type=Path, help="the training checkpoint (e.g. RUN/last.pt)")
    s.add_argument("name", help="the model's name: writes NAME.pt and NAME.json")
    s.add_argument("--log", action="append", default=[], help="run logs (float run, QAT run) for the wall time")
    s.add_argument("--command", action="append", default=[], help="the training commands, in order")
    s.add_argument("--recipe", default=None, help="the one command that redoes every stage (recipes/avsr_models.sh)")
    s.add_argument("--count", type=positive_int, default=None, help="unseen clips per condition (default all)")
    s.add_argument("--snrs", default=default_snrs, numbers=True,
                   help=f"conditions measured for the card: SNRs in dB or 'clean' (default {default_snrs})")
    s.add_argument("--dest", type=Path, default=None, help="folder to write to (default: the shipped models' folder)")
    s.set_defaults(func=_cmd_ship)


def _add_export_akida(asub: SubCommands) -> None:
    """Register ``export-akida``: the model's parts as Akida v1 models, and how they map onto an AKD1000."""
    x = asub.add_parser("export-akida", help="write a QAT model's parts as Akida v1 models (.fbz) and print how "
                                             "they map onto an AKD1000 (needs the akida extra)")
    x.add_argument("--model", default="av", help="shipped name (av, audio, video) or a QAT .pt path (default av)")
    x.add_argument("--out", type=Path, required=True,
                   help="folder for <part>.fbz (image, video, spec, head) and mapping.json")
    x.add_argument("--json", action="store_true", help="print the mapping as JSON instead of a table")
    x.set_defaults(func=_cmd_export_akida)


# --- handlers -------------------------------------------------------------------------

def _cmd_train(args) -> int:
    from navir_avsr.training.trainer import TrainConfig, train

    if args.qat and not args.init:
        raise UserError("--qat fine-tunes a float model: give --init FLOAT_CHECKPOINT")
    if args.init and not Path(args.init).is_file():
        raise UserError(f"--init {args.init}: no such file")
    check_noise(args.noise, mixture=True, flag=None)
    snrs = None if args.train_snrs is None else snr_list(args.train_snrs, "--train-snrs")
    model_kwargs = {k: v for k, v in (("alpha_spec", args.alpha_spec), ("alpha_image", args.alpha_image))
                    if v is not None}
    if any(not 0 < v <= 1 for v in model_kwargs.values()):
        raise UserError("--alpha-spec and --alpha-image must lie in (0, 1]")
    if args.fusion:
        if args.modality != "av":
            raise UserError("--fusion is an av model's head: give --modality av")
        model_kwargs["fusion"] = True
    try:
        cfg = TrainConfig(modality=args.modality, noise_train=args.noise_train, qat=args.qat, init=args.init,
                          out=str(args.out), epochs=args.epochs, epoch_clips=args.epoch_clips, batch=args.batch,
                          lr=args.lr, weight_decay=args.weight_decay, warmup=args.warmup, val_count=args.val_count,
                          max_clips=args.max_clips, noise=args.noise, geom_p=args.geom_p, spec_p=args.spec_aug,
                          seed=args.seed, save_every=args.save_every,
                          threads=args.threads, corpus_seed=args.corpus_seed, train_speakers=args.train_speakers,
                          unseen_speakers=args.unseen_speakers, voices=args.voices,
                          train_sentences=args.train_sentences, init_encoders=tuple(args.init_encoders),
                          finetune=args.continue_from,
                          model_kwargs=model_kwargs, room_p=args.room_p, mic_p=args.mic_p, tempo_p=args.tempo_p,
                          video_fault_p=args.video_fault_p, video_loss_p=args.video_loss_p,
                          audio_fault_p=args.audio_fault_p, codec_p=args.codec_p, spec_norm=args.spec_norm,
                          frame_norm=args.frame_norm,
                          spec_lifter=args.spec_lifter, warp=args.warp, corpus=args.corpus,
                          protocol=args.protocol, range_lr=args.range_lr, aug_ratio=args.aug_ratio,
                          sparsity=args.sparsity, sparsity_ramp=args.sparsity_ramp, threshold_lr=args.threshold_lr,
                          distill_from=args.distill_from, distill_weight=args.distill_weight,
                          distill_temp=args.distill_temp, chatter_p=args.chatter_p,
                          **({"snrs_db": snrs} if snrs else {}))
        result = train(cfg, resume=args.resume, progress=not args.no_progress,
                       corpus=corpus_of(args, needs_video=args.modality != "audio"))
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    print(json.dumps({**result, "wall_s": round(result["wall_s"], 1), "command": " ".join(sys.argv)}))
    return 0


def _cmd_eval(args) -> int:
    from navir_avsr.training.evaluate import evaluate

    if args.snr_db is not None:
        check_noise(args.noise, flag=None)
    rec = _load(args.model, args.threads, args.backend)
    corpus = corpus_of(args, needs_video=rec.needs_video)
    if rec.grammar is not corpus.grammar:
        raise UserError(f"model {rec.name!r} decodes the {rec.grammar.name} grammar; this corpus speaks "
                        f"{corpus.grammar.name}")
    try:
        items = corpus.items(args.split, args.protocol)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    if args.count is not None and args.count > len(items):
        raise UserError(f"split {args.split!r} holds {len(items)} clips; cannot evaluate {args.count}")
    out = evaluate(rec, corpus, split=args.split, protocol=args.protocol, snr_db=args.snr_db, noise=args.noise,
                   count=args.count, seed=args.seed, progress=not args.no_progress, reverb=args.reverb,
                   video_degrade=args.video_degrade)
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


def _default_slots() -> dict[str, str]:
    from navir_avsr.model.recognizer import models_dir, shipped_models
    from navir_avsr.training.report import row_of_card

    slots = {}
    for name in shipped_models():
        card_path = models_dir() / f"{name}.json"
        try:
            card = json.loads(card_path.read_text())
            tc = card["train_config"]
            slots[f"{row_of_card(tc['modality'], tc.get('noise_train'))}/{'qat' if tc.get('qat') else 'float'}"] = name
        except (OSError, ValueError, KeyError):
            continue
    return slots


def _cmd_report(args) -> int:
    from navir_avsr.training.report import make_report

    slots = {}
    for s in args.model:
        key, eq, model = s.partition("=")
        if not eq or not model:
            raise UserError(f"--model {s!r}: expected ROW/VARIANT=MODEL")
        slots[key] = model
    if not args.model:
        slots = _default_slots()
    for model in set(slots.values()):
        _load(model)  # fail on a bad model before any evaluation
    snrs = list(snr_list(args.snrs, "--snrs"))
    check_noise(args.noise, flag=None)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    try:
        blob = make_report(slots, corpus_of(args), args.out, count=args.count, snrs=snrs, noise=args.noise,
                           seed=args.seed, log=lambda m: print(m, file=sys.stderr, flush=True),
                           conditions=not args.no_conditions)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    print(json.dumps({"report": str(args.out / "report.md"), "plot": str(args.out / "snr_curves.png"),
                      "slots": blob["models"]}))
    return 0


def _read_inputs(wav: Path | None, video: Path | None):
    from navir_avsr.media.io import MediaError, read_audio, read_video

    audio = frames = None
    try:
        if wav is not None:
            audio = read_audio(wav, SAMPLE_RATE)
        if video is not None:
            frames, fps = read_video(video, gray=True)
            if abs(fps - FPS) > 0.01:
                import numpy as np

                # The model reads 25 fps; take the nearest frame of the file for each 25 fps instant.
                n = max(1, int(round(frames.shape[0] * 25.0 / fps)))
                frames = frames[np.minimum((np.arange(n) * fps / FPS).round().astype(int), frames.shape[0] - 1)]
    except MediaError as exc:
        raise UserError(str(exc)) from exc
    return audio, frames


def _cmd_recognize(args) -> int:
    from navir_avsr.model.recognizer import RecognitionError

    if args.wav is None and args.video is None:
        raise UserError("give a WAV file, --video MP4, or both")
    model = args.model or ("av" if args.wav is not None and args.video is not None else
                           "audio" if args.wav is not None else "video")
    rec = _load(model, args.threads, args.backend)
    if rec.needs_audio and args.wav is None:
        raise UserError(f"model {rec.name!r} ({rec.modality}) needs a WAV file")
    if rec.needs_video and args.video is None:
        raise UserError(f"model {rec.name!r} ({rec.modality}) needs --video MP4 of the lips")
    audio, frames = _read_inputs(args.wav if rec.needs_audio else None, args.video if rec.needs_video else None)
    t0 = time.perf_counter()
    try:
        r = rec.recognize(audio, SAMPLE_RATE, frames)
    except RecognitionError as exc:
        raise UserError(f"cannot recognise: {exc}") from exc
    out = {**r.to_dict(), "model": rec.name, "seconds": round(time.perf_counter() - t0, 4),
           "wav": None if args.wav is None else str(args.wav), "video": None if args.video is None else str(args.video)}
    if args.json:
        print(json.dumps(out))
    else:
        flag = ("" if r.reliable else
                f"  [unreliable: {'fallback ' + r.fallback if r.fallback else 'greedy reads ' + repr(r.greedy)}]")
        print(f"{r.sentence}  ->  {r.command}{flag}")
    return 0


def _cmd_energy(args) -> int:
    from navir_avsr.model.nn.navir import model_inputs
    from navir_avsr.model.recognizer import shipped_models
    from navir_avsr.training.energy import energy_table, estimate, sentence_features
    from navir_avsr.training.evaluate import sample_items

    names = args.model or shipped_models()
    if not names:
        raise UserError("no shipped models; give --model PATH")
    corpus = corpus_of(args)
    items = sample_items(corpus.items("unseen"), args.count, 0)
    rows = []
    for name in names:
        rec = _load(name)
        m = rec.model
        clips = [corpus.load(it) for it in items]
        batches = [model_inputs(m, [rec.features_of(c.audio, c.sample_rate, c.frames)])[0] for c in clips]
        feats = sentence_features(rec.features, args.seconds)
        rows.append(estimate(m, feats, name=f"{rec.name} ({rec.modality}{', QAT' if rec.quantized else ''})",
                             rate_batches=batches))
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=2))
    else:
        print(f"Per sentence = a {args.seconds:g} s clip; firing rate on {len(items)} unseen-speaker clips (clean).\n")
        print(energy_table(rows))
    return 0


def _cmd_export_akida(args) -> int:
    from navir_avsr.model.nn.akida_engine import (
        AkidaUnavailable,
        EngineExportError,
        export_model,
        map_part,
        mapping_table,
    )
    from navir_avsr.model.nn.check import AkidaIncompatible

    rec = _load(args.model)
    try:
        parts = export_model(rec.model, rec.features)
    except (AkidaIncompatible, EngineExportError, AkidaUnavailable) as exc:
        raise UserError(f"{rec.name}: {exc}") from exc
    mappings = [map_part(parts.models[p], p) for p in parts.models]
    unmapped = [m for m in mappings if not m.hw_only]
    if unmapped:  # refused before anything is written: such a model does not run on the chip
        m = unmapped[0]
        raise UserError(f"{rec.name}: the {m.part} part does not fit an AKD1000 in hardware "
                        f"({m.nps} of {m.device_nps} NPs in a minimal mapping): {m.hw_only_error}")
    paths = parts.save(args.out)
    report = {"model": rec.info(), "akida": parts.meta.get("akida"), "files": {p: str(v) for p, v in paths.items()},
              "parts": [m.to_dict() for m in mappings]}
    from navir_avsr.runtime.atomic import atomic_write

    text = json.dumps(report, indent=2) + "\n"
    atomic_write(Path(args.out) / "mapping.json", lambda tmp: tmp.write_text(text))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{rec.name} ({rec.modality}) -> {args.out}: {', '.join(p.name for p in paths.values())}\n")
        print(mapping_table(mappings))
    return 0


def _cmd_finetune(args: argparse.Namespace) -> int:
    from navir_avsr.data.corpora import CorpusError
    from navir_avsr.data.named import open_corpus
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.model.recognizer import ModelFileError, model_path
    from navir_avsr.speech.noise import noise_source
    from navir_avsr.training.finetune import FinetuneConfig, finetune

    try:
        modality = load_model_file(model_path(args.model))["config"]["model"]["modality"]
        noise_source(args.noise)
        cfg = FinetuneConfig(model=args.model, out=str(args.out), clips_per_speaker=args.clips_per_speaker,
                             heldout_per_speaker=args.heldout_per_speaker, split=args.split, steps=args.steps,
                             lr=args.lr, batch=args.batch, noise_train=args.noise_train, noise=args.noise,
                             eval_snr_db=args.snr_db, seed=args.seed, threads=args.threads)
        corpus = open_corpus(args.corpus, cache_dir=args.cache, needs_video=modality != "audio")
        result = finetune(cfg, corpus, progress=not args.no_progress,
                          log=lambda m: print(m, file=sys.stderr, flush=True))
    except (ModelFileError, CorpusError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    keys = ("command_accuracy", "wer", "sentence_accuracy", "n")
    print(json.dumps({"model": result["model"], "model_sha256": result["model_sha256"],
                      "finetuned": result["finetuned"], "speakers": result["speakers"],
                      "train_clips": result["train_clips"], "heldout_clips": result["heldout_clips"],
                      "steps": result["steps"], "before": {k: result["before"][k] for k in keys},
                      "after": {k: result["after"][k] for k in keys}, "wall_s": result["wall_s"],
                      "report": str(args.out / "finetune.json")}))
    return 0


def _cmd_ship(args) -> int:
    from navir_avsr.model.recognizer import ModelFileError
    from navir_avsr.training.ship import ship

    conditions = snr_values(args.snrs, "--snrs")
    if not conditions:
        raise UserError(f"--snrs {args.snrs!r}: give at least one SNR or 'clean'")
    try:
        out = ship(args.checkpoint, args.name, logs=args.log, commands=args.command, recipe=args.recipe,
                   count=args.count, conditions=conditions, dest=args.dest)
    except ModelFileError as exc:
        raise UserError(str(exc)) from exc
    print(json.dumps(out))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m agents.cli.avsr ACTION ...``: the same as ``navir avsr ACTION ...``."""
    from . import main as navir

    return navir(["avsr", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
