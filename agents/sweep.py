"""Sweep closed-loop evaluation over SNRs x modalities into a results folder (the headline figure).

:func:`run_sweep` runs :func:`agents.evaluate.evaluate` once per cell
(modality, SNR) with the same seed, so every cell replays the same episodes
(commands, layouts, phrasings, speakers, noise draws) and only the SNR or the
modality changes. The folder gets, as cells finish:

- ``results.jsonl``: one line per cell, appended and flushed at once: the cell's
  summary (``status: "ok"``), ``"not available"`` for a modality whose model is
  not shipped (never a made-up number), or ``"error"`` with the reason;
- ``episodes/<modality>_snr<X>.jsonl``: every episode record of a cell;
- ``sweep.md``: Markdown tables of success rate, command accuracy and success
  given a correct decode (modality rows x SNR columns), rewritten after each cell;
- ``success_vs_snr.png``: success rate against SNR per modality, with 95 %
  Wilson intervals (OpenCV: matplotlib is not a dependency), rewritten after each cell;
- ``versions.json``: settings, library versions (mujoco, gymnasium, numpy, python)
  and each modality's model (file and sha256) or why it is not available.

A sweep interrupted half-way keeps every finished cell; ``resume=True`` reuses
the cells of ``results.jsonl`` whose settings and model match and runs the rest.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["run_sweep", "markdown_table", "plot_success", "wilson"]

# reverb and video_degrade read None from rows written before they existed, which is what they were.
_KEY_FIELDS = ("modality", "snr_db", "episodes_requested", "seed", "noise", "speakers", "verbs", "policy", "model",
               "reverb", "video_degrade")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success proportion ``k / n`` (sound at 0 and n, unlike p +- 2 sigma)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _versions(models: Mapping[str, str]) -> dict:
    import gymnasium
    import mujoco

    from navir_avsr import __version__

    return {"navir": __version__, "mujoco": mujoco.__version__, "gymnasium": gymnasium.__version__,
            "numpy": np.__version__, "python": platform.python_version(), "models": dict(models)}


def _cell_name(modality: str, snr: float) -> str:
    return f"{modality}_snr{snr:+g}".replace("+", "p").replace("-", "m")


def run_sweep(out_dir: str | os.PathLike, snrs: Sequence[float], modalities: Sequence[str], episodes: int, *,
              noise: str = "machinery", speakers: str = "unseen", verbs: Sequence[str] | None = None,
              workers: int = 1, seed: int = 0, policy: str = "scripted", progress: bool = True,
              resume: bool = False, log=None, reverb: float | None = None, video_degrade: str | None = None) -> dict:
    """Run every (modality, SNR) cell and write the results folder (see the module docstring).

    Args:
        out_dir: results folder (created).
        snrs: SNRs in dB.
        modalities: any of ``oracle``, ``av``, ``audio``, ``video``.
        episodes: episodes per cell.
        noise, speakers, verbs, workers, seed, policy, reverb, video_degrade: as in
            :func:`agents.evaluate.evaluate` (the same in every cell).
        progress: tqdm bars per cell.
        resume: reuse matching finished cells of an existing ``results.jsonl``.
        log: a callable taking one line of progress text (e.g. ``print`` to stderr), or None.

    Returns:
        ``{"out_dir", "results", "table", "plot", "versions", "cells": [...], "unavailable": {...}, "rows": [...]}``:
        ``cells`` the headline figures per cell, ``rows`` the full lines of this sweep's cells.

    Raises:
        ValueError: bad modalities, SNRs, counts, verbs, noise, RT60, camera fault or policy, before any
            episode runs.
    """
    from . import evaluate as ev

    snrs = [float(s) for s in snrs]
    if not snrs or not all(math.isfinite(s) for s in snrs):
        raise ValueError(f"the sweep needs finite SNR values in dB, got {snrs}")
    if len(set(snrs)) != len(snrs):
        raise ValueError(f"repeated SNR values in {snrs}")
    modalities = list(dict.fromkeys(modalities))
    if not modalities:
        raise ValueError("the sweep needs at least one modality")
    unknown = [m for m in modalities if m not in ev.MODALITIES]
    if unknown:
        raise ValueError(f"unknown modalities {unknown}; expected some of {ev.MODALITIES}")
    for name, value in (("episodes", episodes), ("workers", workers)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    ev.resolve_policy(policy)
    verbs_list = sorted({c.verb for c in ev.episode_commands(verbs)}, key=ev.VERBS.index)
    from navir_avsr.speech.noise import noise_source

    from navir_avsr.speech.camera import check_degradation
    from navir_avsr.speech.room import check_rt60

    noise_source(noise)  # a bad noise spec fails here, before any cell
    reverb = None if reverb is None else check_rt60(reverb)
    video_degrade = None if video_degrade is None else check_degradation(video_degrade)

    # Which models exist and load, once, before any episode: a missing one becomes
    # "not available" rows instead of an error half-way through the sweep.
    models: dict[str, str] = {}
    unavailable: dict[str, str] = {}
    for m in modalities:
        try:
            rec = ev.recognizer_factory(m)
            models[m] = ev.model_name(m, rec)
            del rec
        except ev.ModelUnavailableError as exc:
            unavailable[m] = str(exc)
            models[m] = f"not available: {exc}"

    out = Path(out_dir)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    settings = {"snrs": snrs, "modalities": modalities, "episodes": episodes, "noise": noise, "speakers": speakers,
                "verbs": verbs_list, "workers": workers, "seed": seed, "policy": policy, "reverb": reverb,
                "video_degrade": video_degrade}
    versions = _versions(models)
    _atomic_write(out / "versions.json", json.dumps({"settings": settings, **versions}, indent=2).encode())

    results_path = out / "results.jsonl"
    previous: dict[tuple, dict] = {}
    if resume and results_path.is_file():
        for line in results_path.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue  # a line cut by a crash
            if row.get("status") == "ok":
                previous[_key(row)] = row
    else:
        results_path.write_text("", encoding="utf-8")

    cells: list[dict] = []
    table_path, plot_path = out / "sweep.md", out / "success_vs_snr.png"

    def publish() -> None:
        _atomic_write(table_path, markdown_table(cells, settings, versions).encode())
        plot_success(cells, plot_path, settings)

    def emit(row: dict, new: bool = True) -> None:
        cells.append(row)
        if new:
            with results_path.open("a", encoding="utf-8") as f:
                f.write(json.dumps(row, default=str) + "\n")
                f.flush()
                os.fsync(f.fileno())
        publish()

    common = {"noise": noise, "speakers": speakers, "verbs": verbs_list, "seed": seed, "policy": policy,
              "episodes_requested": episodes, "reverb": reverb, "video_degrade": video_degrade}
    try:
        for m in modalities:
            for snr in snrs:
                base = {"modality": m, "snr_db": snr, "model": models[m], **common}
                if m in unavailable:
                    emit({**base, "status": "not available", "episodes": 0, "reason": unavailable[m]})
                    continue
                if _key(base) in previous:
                    emit({**previous[_key(base)], "reused": True}, new=False)
                    if log:
                        log(f"sweep: {m} at {snr:g} dB reused from {results_path}")
                    continue
                t0 = time.perf_counter()
                episodes_path = out / "episodes" / f"{_cell_name(m, snr)}.jsonl"
                try:
                    s = ev.evaluate(episodes, modality=m, snr_db=snr, noise=noise, speakers=speakers,
                                    verbs=verbs_list, workers=workers, seed=seed, progress=progress,
                                    out_jsonl=episodes_path, policy=policy, reverb=reverb,
                                    video_degrade=video_degrade)
                except (ev.ModelUnavailableError, ValueError, OSError, RuntimeError) as exc:
                    emit({**base, "status": "error", "episodes": 0, "error": f"{type(exc).__name__}: {exc}"})
                    continue
                row = {**base, **s, "model": s.get("model", models[m]), "status": "ok",
                       "episodes_jsonl": str(episodes_path)}
                row["verbs"] = verbs_list  # the key field, as given
                emit(row)
                if log:
                    log(f"sweep: {m} at {snr:g} dB: success {row['success_rate']}, command accuracy "
                        f"{row['command_accuracy']} ({episodes} episodes, {time.perf_counter() - t0:.1f} s)")
    finally:
        if cells:
            publish()
    return {"out_dir": str(out), "results": str(results_path), "table": str(table_path), "plot": str(plot_path),
            "versions": versions, "unavailable": unavailable,
            "cells": [{k: c.get(k) for k in ("modality", "snr_db", "status", "episodes", "success_rate",
                                              "command_accuracy", "success_given_correct_decode", "reason",
                                              "error")} for c in cells],
            "rows": cells}


def _key(row: Mapping[str, Any]) -> tuple:
    return tuple(json.dumps(row.get(k), sort_keys=True, default=str) for k in _KEY_FIELDS)


# -- table ------------------------------------------------------------------------------
def _conditions(settings: Mapping) -> str:
    """``", RT60 0.6 s, blur lips"`` for a sweep with a room and a camera fault; empty without."""
    out = ""
    if settings.get("reverb") is not None:
        out += f", RT60 {settings['reverb']:g} s"
    if settings.get("video_degrade") is not None:
        out += f", {settings['video_degrade']} lips"
    return out


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}"


def markdown_table(cells: Sequence[Mapping], settings: Mapping, versions: Mapping) -> str:
    """The sweep's Markdown: one table per metric, modality rows x SNR columns.

    A cell reads ``not available`` (no model), ``error`` (the run raised; see
    ``results.jsonl``) or ``pending`` (not run yet, e.g. an interrupted sweep).
    """
    snrs = list(settings["snrs"])
    by = {(c["modality"], float(c["snr_db"])): c for c in cells}
    head = "| modality | " + " | ".join(f"{s:g} dB" for s in snrs) + " |"
    rule = "|---|" + "---:|" * len(snrs)
    out = [
        "# Closed-loop success against SNR",
        "",
        f"Policy `{settings['policy']}`, {settings['speakers']} speakers, `{settings['noise']}` noise"
        f"{_conditions(settings)}, {settings['episodes']} episodes per cell "
        f"(seed {settings['seed']}: the same episodes in every cell), "
        f"verbs {', '.join(settings['verbs'])}. mujoco {versions['mujoco']}, gymnasium {versions['gymnasium']}, "
        f"navir {versions['navir']}. `oracle` gives the policy the true command (a control-side reference, "
        f"not a recognizer).",
        "",
    ]
    metrics = [("Success rate (%)", "success_rate"), ("Command accuracy (%)", "command_accuracy"),
               ("Success given a correct decode (%)", "success_given_correct_decode")]
    for title, field in metrics:
        out += [f"## {title}", "", head, rule]
        for m in settings["modalities"]:
            row = []
            for s in snrs:
                c = by.get((m, s))
                if c is None:
                    row.append("pending")
                elif c["status"] == "not available":
                    row.append("not available")
                elif c["status"] == "error":
                    row.append("error")
                else:
                    row.append(_pct(c.get(field)))
            out.append(f"| {m} | " + " | ".join(row) + " |")
        out.append("")
    out += ["## Models", ""]
    for m in settings["modalities"]:
        out.append(f"- `{m}`: {versions['models'].get(m, '?')}")
    errors = [c for c in cells if c["status"] == "error"]
    if errors:
        out += ["", "## Errors", ""] + [f"- {c['modality']} at {c['snr_db']:g} dB: {c['error']}" for c in errors]
    return "\n".join(out) + "\n"


# -- plot -------------------------------------------------------------------------------
_COLOURS = {"av": (30, 30, 210), "audio": (200, 80, 30), "video": (40, 140, 40), "oracle": (110, 110, 110)}  # BGR


def plot_success(cells: Sequence[Mapping], path: str | os.PathLike, settings: Mapping) -> Path:
    """Success rate (%) against SNR per modality, with 95 % Wilson intervals, drawn with OpenCV to a PNG."""
    import cv2

    W, H, L, R, T, B = 960, 580, 80, 290, 60, 70
    img = np.full((H, W, 3), 255, np.uint8)
    snrs = [float(s) for s in settings["snrs"]]
    x0, x1 = min(snrs), max(snrs)
    if x1 - x0 < 1e-9:
        x0, x1 = x0 - 5, x1 + 5

    def px(x: float, y: float, dx: int = 0) -> tuple[int, int]:
        return (int(round(L + (x - x0) / (x1 - x0) * (W - L - R))) + dx, int(round(T + (1 - y) * (H - T - B))))

    font, aa, black = cv2.FONT_HERSHEY_SIMPLEX, cv2.LINE_AA, (0, 0, 0)
    for y in np.linspace(0, 1, 6):
        cv2.line(img, px(x0, y), px(x1, y), (225, 225, 225), 1)
        cv2.putText(img, f"{100 * y:.0f}", (L - 42, px(x0, y)[1] + 5), font, 0.45, black, 1, aa)
    for x in snrs:
        cv2.line(img, px(x, 0), px(x, 1), (235, 235, 235), 1)
        cv2.putText(img, f"{x:g}", (px(x, 0)[0] - 12, H - B + 22), font, 0.45, black, 1, aa)
    cv2.rectangle(img, px(x0, 1), px(x1, 0), black, 1)
    cv2.putText(img, "SNR (dB)", ((L + W - R) // 2 - 40, H - 20), font, 0.55, black, 1, aa)
    cv2.putText(img, "success rate (%)", (8, T - 12), font, 0.5, black, 1, aa)
    title = (f"Closed-loop success vs SNR ({settings['speakers']} speakers, {settings['noise']} noise"
             f"{_conditions(settings)}, {settings['episodes']} episodes/point)")
    cv2.putText(img, title, (L, 25), font, 0.52, black, 1, aa)

    n_mod = len(settings["modalities"])
    for i, m in enumerate(settings["modalities"]):
        col = _COLOURS.get(m, (140, 40, 160))
        dx = int(round((i - (n_mod - 1) / 2) * 5))  # side by side, so equal rates keep their bars apart
        ly = T + 20 + 28 * i
        ok = sorted((float(c["snr_db"]), c) for c in cells if c["modality"] == m and c["status"] == "ok")
        status = {c["status"] for c in cells if c["modality"] == m}
        label = m + (" (true command)" if m == "oracle" else "")
        if not ok:
            label = f"{m}: " + ("model not available" if "not available" in status else
                                "error" if "error" in status else "pending")
            cv2.putText(img, label, (W - R + 20, ly + 5), font, 0.45, (120, 120, 120), 1, aa)
            continue
        pts = [(x, c["success_rate"]) for x, c in ok if c.get("success_rate") is not None]
        for (a, b), (c, d) in zip(pts, pts[1:]):
            _line(img, px(a, b, dx), px(c, d, dx), col, dashed=m == "oracle")
        for x, c in ok:
            lo, hi = wilson(int(c.get("successes", round(c["success_rate"] * c["episodes"]))), int(c["episodes"]))
            cv2.line(img, px(x, lo, dx), px(x, hi, dx), col, 1, aa)
            for yy in (lo, hi):
                u, v = px(x, yy, dx)
                cv2.line(img, (u - 4, v), (u + 4, v), col, 1, aa)
            cv2.circle(img, px(x, c["success_rate"], dx), 4, col, -1, aa)
        _line(img, (W - R + 20, ly), (W - R + 50, ly), col, dashed=m == "oracle")
        cv2.putText(img, label, (W - R + 58, ly + 5), font, 0.45, black, 1, aa)
    cv2.putText(img, "bars: 95% Wilson intervals", (W - R + 20, H - B), font, 0.4, (90, 90, 90), 1, aa)

    path = Path(path)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"could not encode {path}")
    _atomic_write(path, buf.tobytes())
    return path


def _line(img: np.ndarray, p: tuple[int, int], q: tuple[int, int], col, dashed: bool = False) -> None:
    import cv2

    if not dashed:
        cv2.line(img, p, q, col, 2, cv2.LINE_AA)
        return
    n = max(1, int(np.hypot(q[0] - p[0], q[1] - p[1]) // 8))
    for i in range(0, n, 2):
        a = (int(p[0] + (q[0] - p[0]) * i / n), int(p[1] + (q[1] - p[1]) * i / n))
        b = (int(p[0] + (q[0] - p[0]) * (i + 1) / n), int(p[1] + (q[1] - p[1]) * (i + 1) / n))
        cv2.line(img, a, b, col, 2, cv2.LINE_AA)
