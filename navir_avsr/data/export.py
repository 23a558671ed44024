"""Export corpus clips, with noise mixed in, as plain files a person or another tool can read.

Output folder::

    <id>.wav  <id>.mp4  <id>.align  <id>.json   one clip (see navir_avsr.media.clip)
    manifest.jsonl                              one line per clip: there only once the export is complete
    contact_sheet.png                           lip frames with the words under them

Every file is written whole: clips and the contact sheet atomically
(:mod:`navir_avsr.runtime.atomic`), each manifest line in one write
(:class:`~navir_avsr.runtime.atomic.JsonlAppender`), a line the disk has no room
for not at all. The lines go to ``manifest.jsonl.partial`` as each clip lands,
renamed to ``manifest.jsonl`` once every clip and the contact sheet are in: a
folder with a ``manifest.jsonl`` holds a complete export, one with only the
``.partial`` an incomplete one (an export killed, or stopped by a full disk or a
file-size limit with :class:`~navir_avsr.errors.WriteError`). Running it again
into the same folder starts over (the same seed gives the same bytes), removing
the manifest first and the temporaries a killed run left, so the folder ends as
one uninterrupted run leaves it; with ``resume`` it keeps the clips the partial
manifest lists, once each is checked to be the one this export would write, and
exports the rest, to the same folder.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from navir_avsr.lang.grammar import GrammarError, parse
from navir_avsr.media.clip import Clip
from navir_avsr.runtime.atomic import JsonlAppender, WriteError, atomic_write, remove_stale_temporaries, writing
from navir_avsr.speech.room import REVERB_META, add_reverb, check_rt60

from .corpus import Corpus

__all__ = ["export_split", "contact_sheet", "MANIFEST", "PARTIAL_MANIFEST"]

#: The manifest of a complete export.
MANIFEST = "manifest.jsonl"
#: The manifest while the export runs (and after one that did not finish).
PARTIAL_MANIFEST = MANIFEST + ".partial"


def export_split(
    corpus: Corpus,
    split: str,
    count: int,
    out: str | os.PathLike,
    *,
    protocol: str = "unseen",
    snr_db: float | None = None,
    noise: str = "machinery",
    seed: int = 0,
    progress: bool = True,
    sheet: bool = True,
    reverb: float | None = None,
    resume: bool = False,
) -> Path:
    """Write ``count`` clips of ``split`` to ``out`` with noise at ``snr_db``.

    The clips are a seeded sample of the split; noise and rooms come from the
    test seed family for test splits and the training family otherwise.  With
    ``reverb`` (an RT60 in seconds) each clip's clean speech is first
    reverberated in a room drawn from the clip's generator
    (:func:`navir_avsr.speech.room.add_reverb`), then the noise is mixed.  Clips
    missing from the cache are synthesised (and cached) on the way. ``out`` may hold
    an earlier export: its manifest is removed first and rewritten, its clips of the
    same names replaced, and the temporaries of writers that are gone removed (see the
    module docstring). With ``resume``, the clips listed in ``out``'s
    :data:`PARTIAL_MANIFEST` (an export that did not finish) are kept, not written
    again; each is regenerated in memory and must give its line exactly.

    Returns:
        the path of ``manifest.jsonl``, written last.

    Raises:
        ValueError: ``count`` is not positive or exceeds the split, the noise spec is
            unknown, or the RT60 is bad (:class:`~navir_avsr.speech.room.RoomError`),
            before any clip is written; with ``resume``, a partial manifest of another
            export (other settings), before any clip is written.
        WriteError: a file cannot be written (a read-only folder, a full disk): the
            clips listed in the partial manifest are complete, and ``resume`` continues.
    """
    from tqdm.auto import tqdm

    from navir_avsr.speech.noise import add_noise, noise_source

    if reverb is not None:
        reverb = check_rt60(reverb)
    items = corpus.items(split, protocol)
    if snr_db is not None and (np.isnan(snr_db) or snr_db == -np.inf):
        raise ValueError(f"SNR must be a number of dB or +inf (clean), got {snr_db}")
    if snr_db == np.inf:  # infinitely loud speech over the noise: a clean clip
        snr_db = None
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    if count > len(items):
        raise ValueError(f"split {split!r} holds {len(items)} clips; cannot export {count}")
    is_test = split != "train"
    family = "test" if is_test else "train"
    source = None if snr_db is None else noise_source(noise, split=family)
    order = np.random.default_rng(seed).permutation(len(items))[:count]
    out = Path(out)
    manifest, partial = out / MANIFEST, out / PARTIAL_MANIFEST

    def make(n: int) -> Clip:
        """The ``n``-th clip of this export (the same bytes every time: its generator is seeded by its index)."""
        idx = int(order[n])
        rng = np.random.default_rng([seed, idx])
        clip = add_reverb(corpus.load(items[idx]), reverb, rng, split=family)
        return add_noise(clip, source, snr_db, rng)

    ids = [items[int(i)].clip_id for i in order]
    shown: list[Clip] = []
    kept = _kept_lines(partial, out, ids, make, shown) if resume else []
    with writing(out):
        out.mkdir(parents=True, exist_ok=True)
        manifest.unlink(missing_ok=True)  # the folder is being rewritten: only a complete export has one
    remove_stale_temporaries(out)  # a killed export's half-written files; a live writer's stay
    if resume:  # the partial manifest holds exactly the kept lines (a cut torn line or other clips' go)
        blob = b"".join(kept)
        if not partial.is_file() or partial.read_bytes() != blob:
            atomic_write(partial, lambda p: Path(p).write_bytes(blob))
    try:
        with JsonlAppender(partial, truncate=not resume) as f:
            for n in tqdm(range(len(kept), count), desc=f"export {split}", unit="clip", disable=not progress,
                          initial=len(kept), total=count):
                clip = make(n)
                clip.save(out, ids[n])
                f.append(_manifest_line(ids[n], clip))  # whole, at once: a crash later loses nothing written
                if len(shown) < 6:
                    shown.append(clip)
        if sheet:
            contact_sheet(shown, out / "contact_sheet.png")
        with writing(manifest):
            os.replace(partial, manifest)  # complete: every clip and the sheet are in
    except WriteError as exc:
        listed = len(_lines(partial))
        if listed and not exc.hint:
            exc.hint = f"the {listed} clips listed in {partial} are complete (--resume continues)"
        raise
    return manifest


def _lines(path: Path) -> list[bytes]:
    """The whole lines (ending in a newline) of ``path``; none for a missing or unreadable file."""
    try:
        data = path.read_bytes()
    except OSError:
        return []
    return [line for line in data.splitlines(keepends=True) if line.endswith(b"\n")]


def _kept_lines(partial: Path, out: Path, ids: Sequence[str], make: Callable[[int], Clip],
                shown: list[Clip]) -> list[bytes]:
    """The lines of ``partial`` a resumed export keeps: the longest prefix of ``ids`` whose clips are on disk.

    Line ``n`` must be the one this export writes for clip ``ids[n]``, which ``make(n)`` regenerates in
    memory; the first six clips kept are appended to ``shown`` for the contact sheet.

    Raises:
        ValueError: a line of another clip, or of the same clip with other conditions (another export).
    """
    kept: list[bytes] = []
    for n, raw in enumerate(_lines(partial)[:len(ids)]):
        try:
            theirs = json.loads(raw)
        except ValueError:
            break  # a line torn by a kill: the clips from here are exported again
        if not isinstance(theirs, dict) or theirs.get("id") != ids[n]:
            raise ValueError(f"cannot resume the export in {out}: line {n + 1} of {partial} is not clip {ids[n]} "
                             f"(another export: other split, protocol or seed); run it without resume to start over")
        if not all((out / name).is_file() for name in (theirs.get("files") or {}).values()):
            break  # its files were removed since: exported again from here
        clip = make(n)
        ours = json.loads(json.dumps(_manifest_line(ids[n], clip), default=str))
        if theirs != ours:
            raise ValueError(f"cannot resume the export in {out}: clip {ids[n]} was exported with other conditions "
                             f"({theirs} there, {ours} now); run it without resume to start over")
        kept.append(raw)
        if len(shown) < 6:
            shown.append(clip)
    return kept


def _manifest_line(clip_id: str, clip: Clip) -> dict:
    try:
        command = parse(clip.sentence).to_dict()
    except GrammarError:  # a GRID sentence has no robot command
        command = None
    return {
        "id": clip_id,
        "sentence": clip.sentence,
        "command": command,
        "speaker": clip.speaker,
        "snr_db": clip.snr_db,
        "noise": clip.noise,
        "reverb": clip.meta.get(REVERB_META),
        "duration": round(clip.duration, 4),
        "n_frames": int(len(clip.frames)),
        "files": {ext: f"{clip_id}.{ext}" for ext in ("wav", "mp4", "align", "json")},
    }


def contact_sheet(clips: Sequence[Clip], path: str | os.PathLike, *, scale: int = 2) -> Path:
    """Save a PNG grid: one row per clip, the lip frame at the middle of each word, the word beneath.

    This is what the recognizer's video stream sees, at ``scale`` times its size.
    """
    import cv2

    if not clips:
        raise ValueError("contact_sheet needs at least one clip")
    h, w = clips[0].frame_size
    cell_w, cell_h, label_h, margin = w * scale, h * scale, 16, 4
    n_cols = max(len(c.words) for c in clips)
    header_h = 14
    row_h = header_h + cell_h + label_h + margin
    sheet = np.full((row_h * len(clips) + margin, margin + n_cols * (cell_w + margin), 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for r, clip in enumerate(clips):
        y0 = margin + r * row_h
        snr = "clean" if clip.snr_db is None else f"{clip.noise} {clip.snr_db:+g} dB"
        if clip.meta.get(REVERB_META) is not None:
            snr += f", RT60 {clip.meta[REVERB_META]:g} s"
        cv2.putText(sheet, f"{clip.speaker}  |  {snr}", (margin, y0 + 10), font, 0.35, (60, 60, 60), 1, cv2.LINE_AA)
        for c, word in enumerate(clip.words):
            t = 0.5 * (word.start + word.end)
            k = min(len(clip.frames) - 1, int(t * clip.fps))
            img = cv2.resize(clip.frames[k], (cell_w, cell_h), interpolation=cv2.INTER_NEAREST)
            x = margin + c * (cell_w + margin)
            sheet[y0 + header_h : y0 + header_h + cell_h, x : x + cell_w] = img[..., None]
            (tw, _), _ = cv2.getTextSize(word.word, font, 0.4, 1)
            cv2.putText(
                sheet, word.word, (x + max(0, (cell_w - tw) // 2), y0 + header_h + cell_h + 12),
                font, 0.4, (0, 0, 0), 1, cv2.LINE_AA,
            )
    path = Path(path)
    ok, data = cv2.imencode(path.suffix or ".png", sheet)  # the format of the name, as cv2.imwrite picks it
    if not ok:
        raise OSError(f"could not write {path}")
    atomic_write(path, lambda p: Path(p).write_bytes(data.tobytes()))  # never a half-written sheet
    return path
