"""Sweep closed-loop evaluation over SNRs x modalities into a results folder (the headline figure).

:func:`run_sweep` runs :func:`agents.evaluate.evaluate` once per cell
(modality, SNR) with the same seed, so every cell replays the same episodes
(commands, layouts, phrasings, speakers, noise draws) and only the SNR or the
modality changes. The folder gets, as cells finish:

- ``results.jsonl``: one line per cell, appended whole (one write, fsynced:
  :class:`~navir_avsr.runtime.atomic.JsonlAppender`) as the cell ends: the cell's
  summary (``status: "ok"``), ``"not available"`` for a modality whose model is
  not shipped (never a made-up number), or ``"error"`` with the reason;
- ``episodes/<modality>_snr<X>.jsonl``: every episode record of a cell, appended
  as each episode ends;
- ``sweep.md``: Markdown tables of success rate, command accuracy and success
  given a correct decode (modality rows x SNR columns), rewritten after each cell;
- ``success_vs_snr.png``: success rate against SNR per modality, with 95 %
  Wilson intervals (matplotlib: :func:`success_figure`), rewritten after each cell;
- ``versions.json``: settings, library versions (mujoco, gymnasium, numpy, python)
  and each modality's model (file and sha256) or why it is not available.

A sweep interrupted half-way keeps every finished cell and the finished episodes
of the cell it was in; ``resume=True`` reuses the cells of ``results.jsonl`` whose
settings and model match, and runs each other cell on from the episodes its file
already holds (:func:`agents.evaluate.evaluate` with ``resume``). A cell whose
episodes file cannot be resumed (written with other settings, or not by
``evaluate``) is run afresh, its file overwritten: the file belongs to the results
folder, and the cell's settings are those of this sweep. A folder that cannot take
a write (a full disk, a read-only folder) stops the sweep with
:class:`~navir_avsr.errors.WriteError`, not an error row per cell: every file it
leaves is whole (lines are cut back, tables and figures replaced atomically).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from navir_avsr.runtime.atomic import JsonlAppender, WriteError, atomic_write, writing
from navir_avsr.runtime.backends import LocalBackend
from navir_avsr.runtime.versions import versions as software_versions

__all__ = ["run_sweep", "markdown_table", "plot_success", "success_figure", "wilson"]

# reverb and video_degrade read None from rows written before they existed, which is what they were.
_KEY_FIELDS = ("modality", "snr_db", "episodes_requested", "seed", "noise", "speakers", "verbs", "policy", "model",
               "reverb", "video_degrade")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a success proportion ``k / n`` (sound at 0 and n, unlike p +- 2 sigma).

    ``z`` is the normal quantile: 1.96 gives the usual 95 % interval. Computed by
    ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")`` at the confidence level
    ``2 * Phi(z) - 1`` of that ``z`` (0.9500042 for 1.96, so the bounds are those of z = 1.96
    exactly). ``n <= 0`` (no episode) gives the uninformative ``(0.0, 1.0)``.

    Raises:
        ValueError: ``k`` outside ``0..n``.
    """
    if n <= 0:
        return 0.0, 1.0
    from scipy.stats import binomtest, norm

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=float(2 * norm.cdf(z) - 1), method="wilson")
    return float(ci.low), float(ci.high)


def _cell_name(modality: str, snr: float) -> str:
    return f"{modality}_snr{snr:+g}".replace("+", "p").replace("-", "m")


def run_sweep(out_dir: str | os.PathLike, snrs: Sequence[float], modalities: Sequence[str], episodes: int, *,
              noise: str = "machinery", speakers: str = "unseen", verbs: Sequence[str] | None = None,
              workers: int = 1, seed: int = 0, policy: str = "scripted", progress: bool = True,
              resume: bool = False, log=None, reverb: float | None = None, video_degrade: str | None = None,
              backend=None) -> dict:
    """Run every (modality, SNR) cell and write the results folder (see the module docstring).

    Args:
        out_dir: results folder (created).
        snrs: SNRs in dB.
        modalities: any of ``oracle``, ``av``, ``audio``, ``video``.
        episodes: episodes per cell.
        noise, speakers, verbs, workers, seed, policy, reverb, video_degrade: as in
            :func:`agents.evaluate.evaluate` (the same in every cell).
        progress: tqdm bars per cell.
        resume: reuse matching finished cells of an existing ``results.jsonl`` and run the other cells on
            from the episodes their files hold (see the module docstring).
        log: a callable taking one line of progress text (e.g. ``print`` to stderr), or None.
        backend: where every cell's episodes run (:mod:`navir_avsr.runtime.backends`, e.g. a ``RayBackend``,
            whose workers then keep their env and model from cell to cell); None: ``workers`` local processes.

    Returns:
        ``{"out_dir", "results", "table", "plot", "versions", "episodes", "errors", "crash_rate", "cells": [...],
        "unavailable": {...}, "errored_cells": [...], "rows": [...]}``: ``episodes`` and ``errors`` (crashed
        episodes) summed over the finished cells, ``crash_rate`` their ratio (None when no cell ran), ``cells``
        the headline figures per cell, ``errored_cells`` one ``{"modality", "snr_db", "error"}`` per cell whose
        run raised (status ``"error"``; a modality without a model is ``unavailable``, not an error), ``rows``
        the full lines of this sweep's cells.

    Raises:
        ValueError: bad modalities, SNRs, counts, verbs, noise, RT60, camera fault or policy, before any
            episode runs.
        WriteError: the folder cannot be written (read-only: before any episode runs; full: the sweep
            stops at once, every file in it whole, so ``resume`` continues from its finished cells and episodes).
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
    backend = backend or LocalBackend(workers)
    ev.resolve_policy(policy)
    verbs_list = sorted({c.verb for c in ev.episode_commands(verbs)}, key=ev.VERBS.index)
    from navir_avsr.speech.camera import check_degradation
    from navir_avsr.speech.noise import noise_source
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
    with writing(out / "episodes"):
        (out / "episodes").mkdir(parents=True, exist_ok=True)
    settings = {"snrs": snrs, "modalities": modalities, "episodes": episodes, "noise": noise, "speakers": speakers,
                "verbs": verbs_list, "seed": seed, "policy": policy, "reverb": reverb, "video_degrade": video_degrade,
                **backend.describe()}
    versions = software_versions("navir", "mujoco", "gymnasium", "numpy", "python", models=dict(models))
    versions_json = json.dumps({"settings": settings, **versions}, indent=2).encode()
    atomic_write(out / "versions.json", lambda p: p.write_bytes(versions_json))

    results_path = out / "results.jsonl"
    previous: dict[tuple, dict] = {}
    if resume and results_path.is_file():
        for line in results_path.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue  # a line cut by a crash
            if isinstance(row, dict) and row.get("status") == "ok":
                previous[_key(row)] = row
    # Appends after the kept rows on resume (a torn last row is ended first, so no new row is glued to it).
    results = JsonlAppender(results_path, truncate=not resume, fsync=True)

    cells: list[dict] = []
    table_path, plot_path = out / "sweep.md", out / "success_vs_snr.png"

    def publish() -> None:
        table = markdown_table(cells, settings, versions).encode()
        atomic_write(table_path, lambda p: p.write_bytes(table))
        plot_success(cells, plot_path, settings)

    def emit(row: dict, new: bool = True) -> None:
        cells.append(row)
        if new:
            results.append(row)
        publish()

    def run_cell(m: str, snr: float, episodes_path: Path) -> dict:
        def run(again: bool) -> dict:
            return ev.evaluate(episodes, modality=m, snr_db=snr, noise=noise, speakers=speakers, verbs=verbs_list,
                               backend=backend, seed=seed, progress=progress, out_jsonl=episodes_path,
                               policy=policy, reverb=reverb, video_degrade=video_degrade, resume=again, log=log)

        if not (resume and episodes_path.is_file()):
            return run(False)
        try:
            return run(True)
        except ValueError as exc:  # another run's episodes (the settings were checked before the sweep)
            if log:
                log(f"sweep: {m} at {snr:g} dB starts afresh: {exc}")
            return run(False)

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
                    s = run_cell(m, snr, episodes_path)
                except WriteError:
                    raise  # the folder cannot take more: no other cell could be written either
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
    except WriteError as exc:
        exc.hint = f"the finished cells and episodes are kept in {out} (--resume continues)"
        _close_after_error(results, cells, publish)
        raise
    except BaseException:
        _close_after_error(results, cells, publish)
        raise
    results.close()
    if cells:
        publish()
    # Crashed episodes over every finished cell (reused ones too): what --max-crash-rate judges.
    ran = [c for c in cells if c.get("status") == "ok"]
    episodes_run, crashed = sum(int(c["episodes"]) for c in ran), sum(int(c.get("errors") or 0) for c in ran)
    return {"out_dir": str(out), "results": str(results_path), "table": str(table_path), "plot": str(plot_path),
            "versions": versions, "unavailable": unavailable,
            "errored_cells": [{"modality": c["modality"], "snr_db": c["snr_db"], "error": c.get("error")}
                              for c in cells if c.get("status") == "error"],
            "episodes": episodes_run, "errors": crashed,
            "crash_rate": round(crashed / episodes_run, 6) if episodes_run else None,
            "cells": [{k: c.get(k) for k in ("modality", "snr_db", "status", "episodes", "success_rate",
                                              "command_accuracy", "success_given_correct_decode", "errors",
                                              "crash_rate", "reason", "error")} for c in cells],
            "rows": cells}


def _close_after_error(results: JsonlAppender, cells: list, publish) -> None:
    """Close ``results`` and publish the finished ``cells`` as far as the disk lets: the error being raised is
    the one to report, not a second one of the same full disk."""
    for step in (results.close, publish if cells else None):
        if step is not None:
            try:
                step()
            except WriteError:
                pass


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
_COLOURS = {"av": "#d21e1e", "audio": "#1e50c8", "video": "#288c28", "oracle": "#6e6e6e"}
_OTHER_COLOUR = "#a0288c"
_MUTED = "#787878"  # legend text of a modality with nothing to draw


def success_figure(cells: Sequence[Mapping], settings: Mapping):
    """The figure :func:`plot_success` saves, as a :class:`matplotlib.figure.Figure` (Agg canvas).

    One axes: success rate (%) against SNR (dB), x ticks at ``settings["snrs"]``. Per modality
    with finished cells (status ``ok``), in ``settings["modalities"]`` order: one line
    (x = SNR, y = 100 * success_rate, circle markers; dashed for ``oracle``) labelled with the
    modality (``"oracle (true command)"``), and one errorbar container over the same points whose
    bars span the 95 % Wilson interval (:func:`wilson` of successes over episodes), in %. Modalities
    drawn side by side are shifted a few pixels apart on screen (their data stay at the true SNR),
    so equal rates keep their bars apart. A modality with no finished cell gets only a legend
    entry: ``"<m>: model not available"``, ``"<m>: error"`` or ``"<m>: pending"``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.transforms import offset_copy

    # 960 x 580 px; fixed axes margins (no automatic layout), so the same data give the same picture.
    W, H, L, R, T, B = 960, 580, 80, 290, 60, 70
    fig = Figure(figsize=(W / 100, H / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((L / W, B / H, (W - L - R) / W, (H - T - B) / H))
    snrs = [float(s) for s in settings["snrs"]]
    x0, x1 = min(snrs), max(snrs)
    if x1 - x0 < 1e-9:
        x0, x1 = x0 - 5, x1 + 5
    pad = 0.03 * (x1 - x0)  # room for the markers and bars at the end points
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(-3, 103)
    ax.set_xticks(snrs, [f"{x:g}" for x in snrs])
    ax.set_yticks(range(0, 101, 20))
    ax.grid(True, color="#e1e1e1", linewidth=1)
    ax.set_axisbelow(True)
    ax.set_xlabel("SNR (dB)")
    ax.set_ylabel("success rate (%)")
    ax.set_title(f"Closed-loop success vs SNR ({settings['speakers']} speakers, {settings['noise']} noise"
                 f"{_conditions(settings)}, {settings['episodes']} episodes/point)", fontsize=10, loc="left")

    n_mod = len(settings["modalities"])
    muted: list[str] = []
    for i, m in enumerate(settings["modalities"]):
        col = _COLOURS.get(m, _OTHER_COLOUR)
        shifted = offset_copy(ax.transData, fig=fig, x=(i - (n_mod - 1) / 2) * 5, y=0, units="dots")
        ok = sorted(((float(c["snr_db"]), c) for c in cells if c["modality"] == m and c["status"] == "ok"),
                    key=lambda xc: xc[0])
        ok = [(x, c) for x, c in ok if c.get("success_rate") is not None]
        if not ok:
            status = {c["status"] for c in cells if c["modality"] == m}
            label = f"{m}: " + ("model not available" if "not available" in status else
                                "error" if "error" in status else "pending")
            ax.plot([], [], linestyle="none", label=label)
            muted.append(label)
            continue
        xs = [x for x, _ in ok]
        ys = [100 * c["success_rate"] for _, c in ok]
        bounds = [wilson(int(c.get("successes", round(c["success_rate"] * c["episodes"]))), int(c["episodes"]))
                  for _, c in ok]
        lo = [y - 100 * b[0] for y, b in zip(ys, bounds)]
        hi = [100 * b[1] - y for y, b in zip(ys, bounds)]
        style = "--" if m == "oracle" else "-"
        ax.plot(xs, ys, color=col, linewidth=2, linestyle=style, marker="o", markersize=6, transform=shifted,
                label=m + (" (true command)" if m == "oracle" else ""))
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt="none", ecolor=col, elinewidth=1, capsize=4, transform=shifted)
    legend = ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False, fontsize=9)
    for text in legend.get_texts():
        if text.get_text() in muted:
            text.set_color(_MUTED)
    fig.text((W - R + 20) / W, B / H, "bars: 95% Wilson intervals", fontsize=8, color="#5a5a5a")
    return fig


def plot_success(cells: Sequence[Mapping], path: str | os.PathLike, settings: Mapping) -> Path:
    """Draw :func:`success_figure` with matplotlib to the PNG ``path`` (atomically) and return ``path``.

    The same cells and settings give the same bytes (fixed size and layout, no version stamp).
    """
    fig = success_figure(cells, settings)
    path = Path(path)
    # no version stamp
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=fig.dpi, metadata={"Software": None}))
    return path
