"""Write a tiny GRID corpus in the layout GRID's archives unpack to (see navir_avsr.data.grid).

Two speakers x two utterances, each 3 s:

    ROOT/s1/<stem>.mpg                     360x288 MPEG-1, 25 fps   (s1.mpg_vcd.zip)
    ROOT/audio_25k/s1/<stem>.wav           25 kHz                   (Zenodo audio_25k.zip)
    ROOT/alignments/s1/align/<stem>.align                           (align tar, extracted into alignments/s1)
    ROOT/s2/video/mpg_6000/<stem>.mpg      720x576 MPEG-1, 25 fps   (s2.mpg_6000.part1.tar)
    ROOT/audio_50k/s2_50kHz/<stem>.wav     50 kHz                   (audio_50k/s2.tar)
    ROOT/alignments/s2/<stem>.align                                 (Zenodo alignments.zip)

The video is a drawn face (skin ellipse, hair, eyebrows, eyes, nose, lips) whose mouth
opens and closes with a sinusoid; the audio is a tone whose loudness follows the opening.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

FPS = 25
N_FRAMES = 75
#: Mouth opening period in seconds (five and a half cycles in three seconds).
OPEN_PERIOD_S = 0.55

# Real GRID alignments, in GRID's 1/25000 s units (s1/bbaf2n's is the first).
ALIGNS: dict[str, list[tuple[int, int, str]]] = {
    "bbaf2n": [(0, 23750, "sil"), (23750, 29500, "bin"), (29500, 34000, "blue"), (34000, 35500, "at"),
               (35500, 41000, "f"), (41000, 47250, "two"), (47250, 53000, "now"), (53000, 74500, "sil")],
    "lgaz8n": [(0, 19000, "sil"), (19000, 25250, "lay"), (25250, 31000, "green"), (31000, 33000, "at"),
               (33000, 39750, "z"), (39750, 45000, "eight"), (45000, 51500, "now"), (51500, 74500, "sil")],
    "sgbp4s": [(0, 16500, "sil"), (16500, 22000, "set"), (22000, 28500, "green"), (28500, 31250, "by"),
               (31250, 36000, "p"), (36000, 42250, "four"), (42250, 44000, "sp"), (44000, 51750, "soon"),
               (51750, 74500, "sil")],
}
SENTENCES = {stem: " ".join(w for _, _, w in a if w not in ("sil", "sp")) for stem, a in ALIGNS.items()}

SPEAKERS = {
    # speaker: (stems, (H, W), audio rate, video dir, audio dir, align dir)
    "s1": (("bbaf2n", "lgaz8n"), (288, 360), 25000, "s1", "audio_25k/s1", "alignments/s1/align"),
    "s2": (("bbaf2n", "sgbp4s"), (576, 720), 50000, "s2/video/mpg_6000", "audio_50k/s2_50kHz", "alignments/s2"),
}


def opening(n_frames: int = N_FRAMES, phase: float = 0.0) -> np.ndarray:
    """The drawn mouth's opening per frame, in [0, 1]."""
    t = np.arange(n_frames) / FPS
    return 0.5 - 0.5 * np.cos(2 * np.pi * t / OPEN_PERIOD_S + phase)


def draw_face(height: int, width: int, open_: float, dx: float = 0.0, dy: float = 0.0) -> np.ndarray:
    """One grayscale frame: a frontal face centred as in GRID, mouth open by ``open_`` in [0, 1]."""
    import cv2

    s = width / 360.0
    img = np.full((height, width), 90, np.uint8)
    cx, cy = int(round(width / 2 + dx * s)), int(round(height * 0.48 + dy * s))

    def p(v: float) -> int:
        return max(1, int(round(v * s)))

    cv2.ellipse(img, (cx, cy - p(20)), (p(70), p(95)), 0, 0, 360, 50, -1)  # hair
    cv2.ellipse(img, (cx, cy + p(5)), (p(62), p(85)), 0, 0, 360, 185, -1)  # skin
    for side in (-1, 1):
        ex, ey = cx + side * p(26), cy - p(20)
        cv2.ellipse(img, (ex, ey - p(14)), (p(16), p(4)), 0, 0, 360, 60, -1)  # eyebrow
        cv2.ellipse(img, (ex, ey), (p(13), p(6)), 0, 0, 360, 235, -1)  # eye white
        cv2.circle(img, (ex, ey), p(5), 30, -1)  # iris
    cv2.line(img, (cx, cy - p(10)), (cx - p(4), cy + p(18)), 150, p(3))  # nose ridge
    cv2.ellipse(img, (cx, cy + p(21)), (p(11), p(5)), 0, 0, 360, 140, -1)  # nostrils
    my, h = cy + p(43), p(3 + 11 * open_)
    cv2.ellipse(img, (cx, my), (p(24), h + p(4)), 0, 0, 360, 110, -1)  # lips
    cv2.ellipse(img, (cx, my), (p(20), h), 0, 0, 360, 25, -1)  # mouth interior
    return cv2.GaussianBlur(img, (0, 0), 1.2 * s)


def face_frames(height: int, width: int, phase: float = 0.0, seed: int = 0) -> np.ndarray:
    """A 3 s clip of :func:`draw_face` with slow head sway and camera noise."""
    rng = np.random.default_rng(seed)
    op = opening(N_FRAMES, phase)
    t = np.arange(N_FRAMES) / FPS
    frames = []
    for i in range(N_FRAMES):
        f = draw_face(height, width, float(op[i]), dx=3 * np.sin(2 * np.pi * t[i] / 3.0),
                      dy=1.5 * np.sin(2 * np.pi * t[i] / 2.0))
        noisy = f.astype(np.float32) + rng.normal(0, 2.0, f.shape)
        frames.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return np.stack(frames)


def write_mpeg1(path: Path, frames: np.ndarray, fps: int = FPS) -> str:
    """Encode grayscale frames as an MPEG-1 program stream (.mpg) as GRID ships; returns the codec used."""
    import av

    codec = "mpeg1video" if "mpeg1video" in av.codecs_available else "libx264"
    with av.open(str(path), mode="w", format="mpeg" if codec == "mpeg1video" else "mp4") as c:
        st = c.add_stream(codec, rate=Fraction(fps))
        st.height, st.width = frames.shape[1], frames.shape[2]
        st.pix_fmt = "yuv420p"
        st.bit_rate = 6_000_000
        st.codec_context.thread_count = 1
        for f in frames:
            vf = av.VideoFrame.from_ndarray(np.repeat(f[..., None], 3, axis=2), format="rgb24")
            for pkt in st.encode(vf):
                c.mux(pkt)
        for pkt in st.encode():
            c.mux(pkt)
    return codec


def write_wav(path: Path, rate: int, phase: float = 0.0) -> None:
    """A 3 s tone whose amplitude follows the mouth opening, plus a faint noise floor."""
    import soundfile as sf

    t = np.arange(int(3.0 * rate)) / rate
    env = 0.5 - 0.5 * np.cos(2 * np.pi * t / OPEN_PERIOD_S + phase)
    rng = np.random.default_rng(rate)
    x = 0.5 * env * np.sin(2 * np.pi * 220 * t) + 0.003 * rng.standard_normal(t.size)
    sf.write(str(path), x.astype(np.float32), rate, subtype="PCM_16")


def write_align(path: Path, stem: str) -> None:
    path.write_text("".join(f"{s} {e} {w}\n" for s, e, w in ALIGNS[stem]))


def write_grid_fixture(root: Path, speakers: tuple[str, ...] | None = None) -> dict[str, dict[str, Path]]:
    """Write the fixture under ``root`` (only ``speakers`` of :data:`SPEAKERS`, if given); returns
    ``{"s1/bbaf2n": {"video": ..., "audio": ..., "align": ...}}``."""
    out: dict[str, dict[str, Path]] = {}
    for k, (speaker, (stems, (h, w), rate, vdir, adir, ldir)) in enumerate(SPEAKERS.items()):
        if speakers is not None and speaker not in speakers:
            continue
        for j, stem in enumerate(stems):
            paths = {"video": root / vdir / f"{stem}.mpg", "audio": root / adir / f"{stem}.wav",
                     "align": root / ldir / f"{stem}.align"}
            for p in paths.values():
                p.parent.mkdir(parents=True, exist_ok=True)
            phase = 0.7 * (2 * k + j)
            write_mpeg1(paths["video"], face_frames(h, w, phase=phase, seed=10 * k + j))
            write_wav(paths["audio"], rate, phase=phase)
            write_align(paths["align"], stem)
            out[f"{speaker}/{stem}"] = paths
    return out
