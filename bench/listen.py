"""``navir listen --from`` on exported clips played back to back as one stream, against ``navir avsr eval``, JSON.

1. ``navir corpus export --split test --count N --seed S`` (unseen speakers; clean, or ``--snr-db``);
2. the clips are joined into one stream (``stream.wav`` + ``stream.mp4``, lip video at 25 fps) with
   ``--pause`` seconds between them: room tone taken from the clips' own lead-in (the background
   before the first word), and the lips held still on the neighbouring frame;
3. ``navir listen --from stream.wav --video stream.mp4 --model M --threads 1`` (one core, played
   as fast as it is consumed unless ``--realtime``), its JSON lines kept;
4. ``navir corpus import`` of the same clips and ``navir avsr eval --corpus ... --split all``: the
   recognizer on each clip whole, the reference accuracy.

Each command the listener printed is matched to the clip whose speech it overlaps. Figures:
``found`` (clips with exactly one command), ``false_alarms`` (commands on no clip), the command
accuracy of both (a clip with no command counts as wrong), ``confirm`` (commands printed as
needing confirmation), and the latency from the true end of speech (the clip's last word, from its
word timings) to the printed command: ``latency_ms`` of the line plus the gap between the
listener's end of speech and the true one (with push-to-talk: from the key release). The targets:
every command found, the same accuracy as the eval, a median latency of at most 100 ms.

``--push-to-talk`` replays the same stream with a key pressed ``--key-lead`` before each clip's
first word and after its last (a scripted operator), through the library (the command line takes
keys from a terminal only): the way to listen in loud machinery, where voice-activity detection
cannot tell speech from noise.

    python bench/listen.py [--count 50] [--snr-db -10] [--model av] [--pause 1.0] [--out DIR] [--push-to-talk]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def navir(*args: str, stdout: bool = True) -> str:
    """Run ``navir ARGS`` in a child on one core (OMP/MKL one thread); its stdout."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [sys.executable, "-c", "import sys; from agents.cli import main; sys.exit(main(sys.argv[1:]))", *args]
    res = subprocess.run(cmd, cwd=ROOT, env=env, text=True,
                         stdout=subprocess.PIPE, stderr=sys.stderr if stdout else subprocess.DEVNULL)
    if res.returncode != 0:
        raise SystemExit(f"navir {' '.join(args)} exited {res.returncode}")
    return res.stdout


def build_stream(clips_dir: Path, out: Path, pause_s: float) -> list[dict]:
    """Join the exported clips of ``clips_dir`` into ``out/stream.{wav,mp4}``; returns each clip's place in it."""
    from navir_avsr.media.io import read_audio, read_video, write_video, write_wav
    from navir_avsr.media.spec import FPS, SAMPLE_RATE

    spf = int(SAMPLE_RATE / FPS)  # samples per video frame: every piece spans whole frames
    pause_frames = max(1, int(round(pause_s * FPS)))
    lines = [json.loads(line) for line in (clips_dir / "manifest.jsonl").read_text().splitlines() if line.strip()]
    audio_parts, frame_parts, truth = [], [], []
    rng = np.random.default_rng(0)
    n = 0  # frames so far

    def room_tone(lead: np.ndarray, frames: int) -> np.ndarray:
        # The background before the first word, mirrored end to end (no clicks) and started at random.
        loop = np.concatenate([lead, lead[::-1]])
        need = frames * spf
        start = int(rng.integers(len(loop)))
        return np.resize(np.roll(loop, -start), need).astype(np.float32)

    for m in lines:
        audio = read_audio(clips_dir / m["files"]["wav"], SAMPLE_RATE)
        frames, _ = read_video(clips_dir / m["files"]["mp4"], gray=True)
        words = json.loads((clips_dir / m["files"]["json"]).read_text())["words"]
        lead = audio[: max(spf, int(words[0][1] * SAMPLE_RATE) - spf)]
        audio_parts.append(room_tone(lead, pause_frames))
        frame_parts.append(np.repeat(frames[:1], pause_frames, axis=0))
        n += pause_frames
        t0 = n / FPS
        need = len(frames) * spf  # the clip's audio made exactly as long as its frames
        if len(audio) < need:
            audio = np.concatenate([audio, np.resize(audio[-spf:][::-1], need - len(audio))])
        audio = audio[:need]
        audio_parts.append(audio)
        frame_parts.append(frames)
        truth.append({"id": m["id"], "sentence": m["sentence"], "command": m["command"], "clip_start": t0,
                      "speech_start": t0 + words[0][1], "speech_end": t0 + words[-1][2],
                      "clip_end": t0 + len(frames) / FPS})
        n += len(frames)
    audio_parts.append(room_tone(lead, pause_frames))
    frame_parts.append(np.repeat(frames[-1:], pause_frames, axis=0))
    out.mkdir(parents=True, exist_ok=True)
    write_wav(out / "stream.wav", np.concatenate(audio_parts), SAMPLE_RATE)
    write_video(out / "stream.mp4", np.concatenate(frame_parts), FPS)
    (out / "truth.jsonl").write_text("".join(json.dumps(t) + "\n" for t in truth))
    return truth


def match(truth: list[dict], heard: list[dict], *, from_release: bool = False) -> dict:
    """Score the listener's command lines against the clips (module docstring).

    With ``from_release`` (push-to-talk) the latency is the lines' own, from the key release.
    """
    per_clip: list[list[dict]] = [[] for _ in truth]
    false_alarms = 0
    for h in heard:
        overlaps = [min(h["t_end"], t["clip_end"]) - max(h["t_start"], t["clip_start"]) for t in truth]
        best = int(np.argmax(overlaps))
        if overlaps[best] > 0:
            per_clip[best].append(h)
        else:
            false_alarms += 1
    found = sum(len(p) == 1 for p in per_clip)
    correct, latencies, confirm = 0, [], 0
    for t, hs in zip(truth, per_clip):
        if len(hs) != 1:
            continue
        h = hs[0]
        correct += h["command"] == t["command"]
        confirm += h["confirm"]
        latencies.append(h["latency_ms"] + (0.0 if from_release else 1000.0 * (h["t_end"] - t["speech_end"])))
    lat = np.asarray(latencies)
    return {"clips": len(truth), "found": found, "missed": sum(not p for p in per_clip),
            "split_into_several": sum(len(p) > 1 for p in per_clip), "false_alarms": false_alarms,
            "command_accuracy": correct / len(truth), "confirm": confirm,
            "latency_ms": {"median": round(float(np.median(lat)), 1) if lat.size else None,
                           "p90": round(float(np.percentile(lat, 90)), 1) if lat.size else None,
                           "max": round(float(lat.max()), 1) if lat.size else None,
                           "reported_median": round(statistics.median(h["latency_ms"] for p in per_clip for h in p), 1)
                           if any(per_clip) else None}}


def push_to_talk(stream: Path, truth: list[dict], model: str, lead_s: float) -> list[dict]:
    """The stream heard through the library with a scripted key (module docstring); the command lines."""
    import torch

    from navir_avsr import Recognizer
    from navir_avsr.live import FileSource, Heard, ListenSettings, listen

    torch.set_num_threads(1)
    keys = [x for t in truth for x in (t["speech_start"] - lead_s, t["speech_end"] + lead_s)]
    source = FileSource(stream / "stream.wav", stream / "stream.mp4", key_times=keys)
    rec = Recognizer.load(model)
    return [o.to_dict() for o in listen(source, rec, ListenSettings(mode="push-to-talk")) if isinstance(o, Heard)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0, help="which clips, and their noise (navir corpus export --seed)")
    ap.add_argument("--snr-db", default=None, help="machinery noise at this SNR (default clean)")
    ap.add_argument("--model", default="av")
    ap.add_argument("--pause", type=float, default=1.0, help="seconds between clips (default 1)")
    ap.add_argument("--realtime", action="store_true", help="play the stream at its own pace")
    ap.add_argument("--cross-check", action="store_true", help="navir listen --cross-check")
    ap.add_argument("--push-to-talk", action="store_true", help="a scripted key instead of voice-activity detection")
    ap.add_argument("--key-lead", type=float, default=0.3,
                    help="with --push-to-talk: the key this long before and after the speech (default 0.3)")
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one)")
    args = ap.parse_args()

    out = args.out or Path(tempfile.mkdtemp(prefix="navir-listen-bench-"))
    clips = out / "clips"
    noise = [] if args.snr_db is None else ["--snr-db", str(args.snr_db)]
    t = time.perf_counter()
    navir("corpus", "export", "--split", "test", "--count", str(args.count), "--seed", str(args.seed),
          "--out", str(clips), *noise, stdout=False)
    truth = build_stream(clips, out, args.pause)
    prep_s = time.perf_counter() - t

    t = time.perf_counter()
    if args.push_to_talk:
        heard = push_to_talk(out, truth, args.model, args.key_lead)
        how = "library, scripted push-to-talk"
    else:
        lines = navir("listen", "--from", str(out / "stream.wav"), "--video", str(out / "stream.mp4"),
                      "--model", args.model, "--threads", "1", *(["--realtime"] if args.realtime else []),
                      *(["--cross-check"] if args.cross_check else []))
        heard = [d for d in map(json.loads, lines.splitlines()) if "sentence" in d]
        how = "navir listen --from"
    listen_s = time.perf_counter() - t
    result = match(truth, heard, from_release=args.push_to_talk)

    corpus = out / "corpus"
    navir("corpus", "import", str(clips), "--out", str(corpus), "--no-progress", stdout=False)
    ev = json.loads(navir("avsr", "eval", "--model", args.model, "--corpus", str(corpus), "--split", "all",
                          "--threads", "1", "--json", "--no-progress"))
    stream_s = truth[-1]["clip_end"] + args.pause
    print(json.dumps({
        "model": args.model, "snr_db": args.snr_db, "clips": args.count, "seed": args.seed, "pause_s": args.pause,
        "how": how, "realtime": args.realtime, "cross_check": args.cross_check, "stream_s": round(stream_s, 1),
        "listen_wall_s": round(listen_s, 1),
        "listen": result, "eval": {"command_accuracy": ev["command_accuracy"], "wer": ev["wer"], "n": ev["n"]},
        "accuracy_equal": result["command_accuracy"] == ev["command_accuracy"],
        "prepare_s": round(prep_s, 1), "out": str(out),
    }, indent=2))


if __name__ == "__main__":
    main()
