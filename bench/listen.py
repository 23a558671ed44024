"""``navir listen --from`` on the real case: commands back to back in noise, noise alone, chatter; JSON.

The streams (built by ``bench/listen_streams.py``, one folder each under ``--out``):

1. **Commands.** ``navir corpus export --split test --count N --seed S`` (unseen speakers, clean), the
   clips joined into one stream (``stream.wav`` + ``stream.mp4``, lips at 25 fps) that *starts with
   speech*: the first clip at t = 0, with only its own short lead-in before its first word. After each
   clip a pause drawn uniformly from ``--pauses`` (0.4-1.5 s, seeded, whole frames; 1.5 s after the
   last): room tone (the next clip's lead-in, mirrored end to end, from a random point) and the lips
   held still on the next clip's first frame.
2. **Noise through the whole stream** for each of ``--conditions`` (default ``clean``,
   ``machinery:10``, ``machinery:0``, ``machinery:-5``, ``machinery:-10``, ``babble:0``): one track
   of the project's noise (``navir_avsr.speech.noise.noise_source(KIND, "test")``), drawn for the
   stream's length from the seed and the kind (the SNRs of a kind share one realisation), mixed
   after joining, pauses included. ``machinery`` picks one of its four classes per draw, so a
   stream hears one machine throughout (named in ``machine``; another seed, another machine). The
   SNR is ``mix_parts``'s per-clip one over the clips together: the noise scaled so its power is the
   mean power of the clips' audio (their spans, not the pauses) over ``10**(snr/10)``; speech and
   noise scaled down together if the sum leaves [-1, 1] (``headroom_scale``). ``snr_db_over_clips``
   and ``snr_db_per_clip`` measure it back (noise power within the spans, as ``mix_parts`` has it).
3. **Noise alone** (``noise-alone``): ``--minutes`` of machinery noise (another draw, its own
   ``machine``) at the level the 0 dB condition uses (mean power that of the clips; scaled down only
   if it peaks above 1, ``headroom_scale``), with the first clip's face saying nothing (its frames
   before the first word, looped).
4. **Chatter** (``chatter``): ``--minutes`` of sentences outside the command language
   (``navir_avsr.lang.chatter.chatter("test")``: questions, remarks, half-commands, mostly in the
   command words) spoken, lips and all, by the same eight unseen speakers as the test export, in
   turn, joined as in 1, clean.

Each stream is played to ``navir listen --from stream.wav --video stream.mp4 --model M --threads 1``
(one core, as fast as it is consumed unless ``--realtime``); its JSON lines are kept (``listen.jsonl``)
and split into command lines (``sentence``) and event lines (``event``, counted by kind in every
condition: ``events``).

Figures. Each command line is matched to the utterance its span overlaps most (none: a false
alarm). Per command condition (``conditions``):

* ``found`` (clips with exactly one command), ``missed`` (none), ``split_into_several``,
  ``false_alarms`` (commands on no clip), ``found_share``;
* ``command_accuracy``: commands equal to the clip's (a clip with none, or several, is wrong);
* ``confirm``: found commands printed as needing confirmation;
* ``latency_ms``: from the true end of speech (the clip's last word, from its word timings) to the
  printed command: the line's ``latency_ms`` plus the gap between the listener's end of speech and
  the true one (median, p90, max; ``reported_median``: the lines' own);
* ``clip_decode``: each clip's span [clip_start, clip_end] cut back out of the noisy stream as the
  listener reads it (the 16-bit WAV, the H.264 lips) and decoded whole by the library
  (``Recognizer.load(M).recognize``, the default backend ``navir listen`` uses, one torch thread):
  the reference accuracy (``unreliable``: decodes the library calls unreliable);
  ``within_1_point``: |listening accuracy - clip accuracy| <= 0.01 (``accuracy_gap``).

Each condition's folder keeps ``stream.wav``, ``listen.jsonl`` (the lines), ``listen.stderr`` and
``clips.jsonl`` (per clip: what was said, the lines matched to it, its clip decode).

``noise_alone``: ``false_commands`` (command lines printed), ``sure`` (of them, lines with
``confirm`` false: would be executed), both also per 10 minutes. ``chatter``: ``utterances``,
``with_command`` (utterances with any command line) and ``accepted_sure`` (with a line whose
``confirm`` is false), their shares, and ``lines_in_pauses`` (lines on no utterance).

The targets (``targets``, each with ``met``): found >= 98 % in every condition; the listening
accuracy within 1 point of the clip decode; at most 1 false command per 10 minutes of noise alone;
at most 2 % of chatter accepted as sure; a median latency of at most 100 ms.

``--push-to-talk`` replays the command streams with a key pressed ``--key-lead`` before each clip's
first word and after its last (a scripted operator) through the library (the command line takes keys
from a terminal only), latency from the key release: the way to listen in loud machinery, where
voice-activity detection cannot tell speech from noise. Nothing is heard without a key, so the
noise-alone and chatter streams are not played then.

The JSON holds every figure, the model (``Recognizer.info()``, the card's training versions, the
file's sha256) and the versions here (navir_avsr, torch, numpy, python, the git commit, and whether
``navir_avsr/`` or ``agents/`` differ from it); ``--table`` writes the figures as a markdown table for
docs. A listener that fails on a stream leaves ``error`` in its figures (a condition without figures
meets no target); the other streams still run.

    python bench/listen.py [--count 50] [--conditions clean,machinery:0,...] [--minutes 10] [--no-extra]
        [--model av] [--seed 0] [--realtime] [--cross-check] [--detector energy] [--lip-gate]
        [--push-to-talk] [--out DIR] [--table FILE]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import listen_streams as ls  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONDITIONS = "clean,machinery:10,machinery:0,machinery:-5,machinery:-10,babble:0"
TARGETS = {"found_share": 0.98, "accuracy_points": 0.01, "false_per_10_min": 1.0, "chatter_sure_share": 0.02,
           "latency_median_ms": 100.0}


def navir(*args: str, stderr: Path | None = None) -> str:
    """Run ``navir ARGS`` in a child on one core (OMP/MKL one thread); its stdout (stderr to ``stderr``)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [sys.executable, "-c", "import sys; from agents.cli import main; sys.exit(main(sys.argv[1:]))", *args]
    with open(stderr, "w") if stderr is not None else open(os.devnull, "w") as err:
        res = subprocess.run(cmd, cwd=ROOT, env=env, text=True, stdout=subprocess.PIPE, stderr=err)
    if res.returncode != 0:
        tail = stderr.read_text()[-2000:] if stderr is not None else ""
        raise RuntimeError(f"navir {' '.join(args)} exited {res.returncode}\n{tail}")
    return res.stdout


def parse_conditions(text: str) -> list[tuple[str, str | None, float | None]]:
    """``clean`` or ``KIND:SNR`` (KIND a ``noise_source`` name), comma-separated: (name, kind, snr)."""
    from navir_avsr.speech.noise.spec import NOISE_NAMES

    out = []
    for name in (c.strip() for c in text.split(",")):
        if name == "clean":
            out.append((name, None, None))
            continue
        kind, _, snr = name.partition(":")
        try:
            value = float(snr)
        except ValueError:
            raise SystemExit(f"--conditions: {name!r} is not clean or KIND:SNR (e.g. machinery:-5)") from None
        if kind not in NOISE_NAMES:
            raise SystemExit(f"--conditions: unknown noise {kind!r}; expected one of {', '.join(NOISE_NAMES)}")
        out.append((name, kind, value))
    return out


def split_lines(lines: list[dict]) -> tuple[list[dict], dict[str, int]]:
    """Command lines, and event lines counted by kind (anything else counted as ``other``)."""
    events: Counter[str] = Counter()
    heard = []
    for d in lines:
        if "sentence" in d:
            heard.append(d)
        else:
            events[d.get("event", "other")] += 1
    return heard, dict(sorted(events.items()))


def listen_file(folder: Path, mp4: Path, args: argparse.Namespace) -> tuple[list[dict], float]:
    """``navir listen --from folder/stream.wav --video mp4``: its JSON lines (kept in ``listen.jsonl``), wall s."""
    t = time.perf_counter()
    out = navir("listen", "--from", str(folder / "stream.wav"), "--video", str(mp4), "--model", args.model,
                "--threads", "1", *(["--realtime"] if args.realtime else []),
                *(["--cross-check"] if args.cross_check else []), *(["--lip-gate"] if args.lip_gate else []),
                *(["--detector", args.detector] if args.detector else []), stderr=folder / "listen.stderr")
    (folder / "listen.jsonl").write_text(out)
    return [json.loads(line) for line in out.splitlines() if line.strip()], time.perf_counter() - t


def push_to_talk(wav: Path, mp4: Path, truth: list[dict], args: argparse.Namespace) -> tuple[list[dict], float]:
    """The stream heard through the library with a scripted key (module docstring): its lines, wall s."""
    import torch

    from navir_avsr import Recognizer
    from navir_avsr.live import FileSource, ListenSettings, listen

    torch.set_num_threads(1)
    keys = [x for t in truth for x in (t["speech_start"] - args.key_lead, t["speech_end"] + args.key_lead)]
    source = FileSource(wav, mp4, key_times=keys)
    rec = Recognizer.load(args.model)
    t = time.perf_counter()
    lines = [o.to_dict() for o in listen(source, rec, ListenSettings(mode="push-to-talk",
                                                                      cross_check=args.cross_check))]
    (wav.parent / "listen.jsonl").write_text("".join(json.dumps(d) + "\n" for d in lines))
    return lines, time.perf_counter() - t


def assign(truth: list[dict], heard: list[dict]) -> tuple[list[list[dict]], int]:
    """Each line to the utterance its span overlaps most: the lines per utterance, and those on none."""
    per: list[list[dict]] = [[] for _ in truth]
    outside = 0
    for h in heard:
        overlaps = [min(h["t_end"], t["clip_end"]) - max(h["t_start"], t["clip_start"]) for t in truth]
        best = int(np.argmax(overlaps)) if overlaps else -1
        if best >= 0 and overlaps[best] > 0:
            per[best].append(h)
        else:
            outside += 1
    return per, outside


def match(truth: list[dict], heard: list[dict], *, from_release: bool = False) -> dict:
    """Score the listener's command lines against the clips (module docstring).

    With ``from_release`` (push-to-talk) the latency is the lines' own, from the key release.
    """
    per_clip, false_alarms = assign(truth, heard)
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
            "found_share": round(found / len(truth), 4), "command_accuracy": round(correct / len(truth), 4),
            "confirm": confirm,
            "latency_ms": {"median": round(float(np.median(lat)), 1) if lat.size else None,
                           "p90": round(float(np.percentile(lat, 90)), 1) if lat.size else None,
                           "max": round(float(lat.max()), 1) if lat.size else None,
                           "reported_median": round(statistics.median(h["latency_ms"] for p in per_clip for h in p), 1)
                           if any(per_clip) else None}}


def clip_decode(rec, audio: np.ndarray, frames: np.ndarray, truth: list[dict]) -> tuple[dict, list[dict]]:
    """Each clip cut back out of the stream and decoded whole (module docstring): accuracy, and per clip."""
    from navir_avsr.media.spec import SAMPLE_RATE

    rows, correct, unreliable = [], 0, 0
    for t in truth:
        a, f = ls.cut(audio, frames, t)
        try:
            r = rec.recognize(a, SAMPLE_RATE, f)
            got, row = (None if r.command is None else r.command.to_dict()), {"sentence": r.sentence,
                                                                              "reliable": r.reliable}
            unreliable += not r.reliable
        except Exception as exc:  # a clip the recognizer refuses counts as wrong, and says why
            got, row = None, {"sentence": None, "error": f"{type(exc).__name__}: {exc}"}
        ok = got is not None and got == t["command"]
        correct += ok
        rows.append({**row, "correct": ok})
    return {"n": len(truth), "correct": correct, "command_accuracy": round(correct / len(truth), 4),
            "unreliable": unreliable}, rows


def score_noise_alone(heard: list[dict], minutes: float) -> dict:
    sure = sum(not h["confirm"] for h in heard)
    return {"minutes": round(minutes, 2), "false_commands": len(heard), "sure": sure,
            "false_per_10_min": round(len(heard) * 10 / minutes, 2), "sure_per_10_min": round(sure * 10 / minutes, 2),
            "sentences": dict(Counter(h["sentence"] for h in heard).most_common(5))}


def score_chatter(truth: list[dict], heard: list[dict]) -> dict:
    per, outside = assign(truth, heard)
    with_command = sum(bool(p) for p in per)
    sure = sum(any(not h["confirm"] for h in p) for p in per)
    n = len(truth)
    return {"utterances": n, "with_command": with_command, "accepted_sure": sure,
            "with_command_share": round(with_command / n, 4), "accepted_sure_share": round(sure / n, 4),
            "lines_in_pauses": outside,
            "accepted_examples": [{"said": t["sentence"], "heard": [h["sentence"] for h in p if not h["confirm"]]}
                                  for t, p in zip(truth, per) if any(not h["confirm"] for h in p)][:10]}


def run_versions(model: str) -> dict:
    """The model (info, its card's training versions, sha256) and what runs here; no MuJoCo import."""
    from navir_avsr import Recognizer
    from navir_avsr.runtime.versions import versions

    rec = Recognizer.load(model)
    sha = hashlib.sha256(rec.path.read_bytes()).hexdigest()[:16] if rec.path is not None else None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, text=True, capture_output=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "navir_avsr", "agents"], cwd=ROOT,
                                    text=True, capture_output=True).stdout.strip())
    except OSError:
        commit, dirty = None, None
    return {"model": model, "model_info": rec.info(), "model_sha256": sha,
            "model_trained_with": rec.card.get("versions"),
            "versions": {**versions(), "git_commit": commit or None, "navir_avsr_or_agents_modified": dirty}}


def targets(result: dict) -> dict:
    """Each target (module docstring) with its figures and whether it is met (None: not measured)."""
    conds = result["conditions"]
    ok = {k: c for k, c in conds.items() if "listen" in c}
    found = {k: c["listen"]["found_share"] for k, c in ok.items()}
    gap = {k: c["accuracy_gap"] for k, c in ok.items()}
    lat = {k: c["listen"]["latency_ms"]["median"] for k, c in ok.items()}
    out = {
        "found_share>=0.98": {"by_condition": found,
                              "met": all(v >= TARGETS["found_share"] for v in found.values()) if found else None},
        "accuracy_within_1_point": {"by_condition": gap,
                                    "met": all(v <= TARGETS["accuracy_points"] + 1e-9 for v in gap.values())
                                    if gap else None},
        "latency_median<=100ms": {"by_condition": lat,
                                  "met": all(v is not None and v <= TARGETS["latency_median_ms"] for v in lat.values())
                                  if lat else None},
    }
    for name, stream, key, bound in (("false_per_10_min<=1", "noise_alone", "false_per_10_min", "false_per_10_min"),
                                     ("chatter_sure<=2%", "chatter", "accepted_sure_share", "chatter_sure_share")):
        value = (result.get(stream) or {}).get(key)
        out[name] = {"value": value, "met": None if value is None else value <= TARGETS[bound]}
    if len(ok) < len(conds):
        for v in out.values():
            if "by_condition" in v:
                v["met"] = False  # a condition that did not run meets nothing
    return out


def table(result: dict) -> str:
    """The figures as markdown: the command conditions, then the noise-alone and chatter streams."""
    def pct(x):
        return "—" if x is None else f"{100 * x:.1f} %"

    rows = ["| condition | found | missed | split | false alarms | accuracy (listen) | accuracy (clips) | within 1 pt "
            "| confirm | latency median / p90 (ms) | events |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, c in result["conditions"].items():
        if "listen" not in c:
            rows.append(f"| {name} | error: {c.get('error', '?').splitlines()[0]} |" + " |" * 10)
            continue
        m, lat = c["listen"], c["listen"]["latency_ms"]
        ev = ", ".join(f"{k} {v}" for k, v in c["events"].items()) or "—"
        rows.append(f"| {name} | {m['found']}/{m['clips']} | {m['missed']} | {m['split_into_several']} "
                    f"| {m['false_alarms']} | {pct(m['command_accuracy'])} "
                    f"| {pct(c['clip_decode']['command_accuracy'])} "
                    f"| {'yes' if c['within_1_point'] else 'no'} | {m['confirm']} | {lat['median']} / {lat['p90']} "
                    f"| {ev} |")
    na, ch = result.get("noise_alone"), result.get("chatter")
    if na or ch:
        rows += ["", "| stream | length | command lines | sure (would run) | rate | events |",
                 "|---|---|---|---|---|---|"]
        if na and "false_commands" in na:
            ev = ", ".join(f"{k} {v}" for k, v in na["events"].items()) or "—"
            rows.append(f"| noise alone ({na['noise']}, 0 dB level) | {na['minutes']} min | {na['false_commands']} "
                        f"| {na['sure']} | {na['false_per_10_min']} false / 10 min ({na['sure_per_10_min']} sure) "
                        f"| {ev} |")
        if ch and "utterances" in ch:
            ev = ", ".join(f"{k} {v}" for k, v in ch["events"].items()) or "—"
            rows.append(f"| chatter (unseen speakers, clean) | {ch['utterances']} utterances, {ch['minutes']} min "
                        f"| {ch['with_command']} utterances ({pct(ch['with_command_share'])}) | {ch['accepted_sure']} "
                        f"| {pct(ch['accepted_sure_share'])} accepted as sure | {ev} |")
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=50, help="commands in the stream (default 50)")
    ap.add_argument("--seed", type=int, default=0, help="which clips (navir corpus export --seed), pauses, noise, "
                                                        "chatter (default 0)")
    ap.add_argument("--conditions", default=DEFAULT_CONDITIONS,
                    help=f"clean or KIND:SNR, comma-separated (default {DEFAULT_CONDITIONS})")
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the noise-alone and chatter streams "
                                                                "(default 10)")
    ap.add_argument("--no-extra", action="store_true", help="skip the noise-alone and chatter streams")
    ap.add_argument("--model", default="av")
    ap.add_argument("--pauses", default="0.4,1.5", help="MIN,MAX seconds between utterances (default 0.4,1.5)")
    ap.add_argument("--realtime", action="store_true", help="play the streams at their own pace")
    ap.add_argument("--cross-check", action="store_true", help="navir listen --cross-check")
    ap.add_argument("--detector", choices=("silero", "energy"), default=None,
                    help="navir listen --detector (default: navir listen's)")
    ap.add_argument("--lip-gate", action="store_true", help="navir listen --lip-gate")
    ap.add_argument("--push-to-talk", action="store_true", help="a scripted key instead of voice-activity detection")
    ap.add_argument("--key-lead", type=float, default=0.3,
                    help="with --push-to-talk: the key this long before and after the speech (default 0.3)")
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--table", type=Path, default=None, help="also write the figures as a markdown table here")
    args = ap.parse_args()
    conditions = parse_conditions(args.conditions)
    pause_range = tuple(float(x) for x in args.pauses.split(","))
    if len(pause_range) != 2 or not 0 < pause_range[0] <= pause_range[1]:
        raise SystemExit(f"--pauses: expected MIN,MAX with 0 < MIN <= MAX, got {args.pauses!r}")
    extra = not args.no_extra and not args.push_to_talk and args.minutes > 0

    import torch

    from navir_avsr import Recognizer

    torch.set_num_threads(1)
    rec = Recognizer.load(args.model, threads=1)  # the default backend, as navir listen's
    out = args.out or Path(tempfile.mkdtemp(prefix="navir-listen-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    clips = out / "clips"
    t = time.perf_counter()
    navir("corpus", "export", "--split", "test", "--count", str(args.count), "--seed", str(args.seed),
          "--out", str(clips), stderr=out / "export.stderr")
    pieces = ls.read_exported(clips)
    stream = ls.join(pieces, np.random.default_rng([args.seed, ls.salt("commands")]), pause_range)
    ls.save(out, frames=stream.frames)
    (out / "truth.jsonl").write_text("".join(json.dumps(x) + "\n" for x in stream.truth))
    _, frames_back = ls.load(mp4=out / "stream.mp4")
    if frames_back.shape != stream.frames.shape:  # the cuts index frames: the video must read back whole
        raise SystemExit(f"{out / 'stream.mp4'} reads back as {frames_back.shape}, written {stream.frames.shape}")
    power = ls.speech_power(stream)
    prep_s = time.perf_counter() - t

    result: dict = {**run_versions(args.model), "seed": args.seed, "clips": args.count, "pauses_s": list(pause_range),
                    "how": "library, scripted push-to-talk" if args.push_to_talk else "navir listen --from",
                    "realtime": args.realtime, "cross_check": args.cross_check,
                    "detector": args.detector or "silero", "lip_gate": args.lip_gate,
                    "stream_s": round(stream.seconds, 1),
                    "first_word_s": round(stream.truth[0]["speech_start"], 3),
                    "speech_rms": round(power ** 0.5, 5), "conditions": {}}
    for name, kind, snr in conditions:
        folder = out / name.replace(":", "_")
        if kind is None:
            audio, mixing = stream.audio, {"noise": None, "snr_db": None}
        else:
            audio, mixing = ls.add_noise(stream, kind, snr, args.seed)
        ls.save(folder, audio=audio)
        audio_back, _ = ls.load(wav=folder / "stream.wav")
        assert audio_back.shape == audio.shape, (audio_back.shape, audio.shape)
        print(f"{name}: listening to {stream.seconds:.0f} s", file=sys.stderr, flush=True)
        cond: dict = dict(mixing)
        try:
            if args.push_to_talk:
                lines, wall = push_to_talk(folder / "stream.wav", out / "stream.mp4", stream.truth, args)
            else:
                lines, wall = listen_file(folder, out / "stream.mp4", args)
        except Exception as exc:  # the listener failing is a result, not the bench's end
            cond["error"] = str(exc)
            print(f"{name}: {exc}", file=sys.stderr, flush=True)
        else:
            heard, events = split_lines(lines)
            cond.update(listen=match(stream.truth, heard, from_release=args.push_to_talk), events=events,
                        listen_wall_s=round(wall, 1))
        ref, rows = clip_decode(rec, audio_back, frames_back, stream.truth)
        cond["clip_decode"] = ref
        per_clip = assign(stream.truth, heard)[0] if "listen" in cond else [[] for _ in rows]
        (folder / "clips.jsonl").write_text("".join(
            json.dumps({"id": t["id"], "said": t["sentence"], "speech": [round(t["speech_start"], 3),
                                                                         round(t["speech_end"], 3)],
                        "heard": [{k: h[k] for k in ("sentence", "confirm", "t_start", "t_end", "latency_ms")}
                                  for h in p], "clip_decode": r}) + "\n"
            for t, p, r in zip(stream.truth, per_clip, rows)))
        if "listen" in cond:
            cond["accuracy_gap"] = round(abs(cond["listen"]["command_accuracy"] - ref["command_accuracy"]), 4)
            cond["within_1_point"] = cond["accuracy_gap"] <= TARGETS["accuracy_points"] + 1e-9
        result["conditions"][name] = cond

    if extra:
        seconds = 60.0 * args.minutes
        folder = out / "noise-alone"
        na, mixing = ls.noise_alone("machinery", power, seconds, ls.quiet_frames(pieces[0], before=True),
                                    args.seed)
        ls.save(folder, na.audio, na.frames)
        print(f"noise alone: listening to {na.seconds:.0f} s", file=sys.stderr, flush=True)
        try:
            lines, wall = listen_file(folder, folder / "stream.mp4", args)
            heard, events = split_lines(lines)
            result["noise_alone"] = {**mixing, **score_noise_alone(heard, na.seconds / 60), "events": events,
                                     "listen_wall_s": round(wall, 1)}
        except Exception as exc:
            result["noise_alone"] = {**mixing, "error": str(exc)}

        folder = out / "chatter"
        t = time.perf_counter()
        pieces_said = ls.speak_chatter(seconds, args.seed, mean_pause_s=sum(pause_range) / 2)
        said = ls.join(pieces_said, np.random.default_rng([args.seed, ls.salt("chatter")]), pause_range)
        ls.save(folder, said.audio, said.frames)
        (folder / "truth.jsonl").write_text("".join(json.dumps(x) + "\n" for x in said.truth))
        prep_s += time.perf_counter() - t
        print(f"chatter: listening to {said.seconds:.0f} s", file=sys.stderr, flush=True)
        try:
            lines, wall = listen_file(folder, folder / "stream.mp4", args)
            heard, events = split_lines(lines)
            result["chatter"] = {"minutes": round(said.seconds / 60, 2), **score_chatter(said.truth, heard),
                                 "events": events, "listen_wall_s": round(wall, 1)}
        except Exception as exc:
            result["chatter"] = {"minutes": round(said.seconds / 60, 2), "error": str(exc)}

    result["targets"] = targets(result)
    result["prepare_s"] = round(prep_s, 1)
    result["out"] = str(out)
    print(json.dumps(result, indent=2))
    if args.table is not None:
        args.table.write_text(table(result))


if __name__ == "__main__":
    main()
