"""Synthetic speakers: an espeak-ng voice plus a face, drawn from a seed.

A speaker is an accent (one of the 8 English voices of espeak-ng), a voice
variant (``+m3``, ``+f2``, ``+Marco`` ...), pitch, pitch range and speaking
rate, and a :class:`Face` that the lip renderer draws.

Unseen-speaker split: espeak is one formant synthesizer, so two speakers that
share an accent and a variant differ only by pitch and rate and sound alike.
The ``unseen`` split therefore holds out whole accents *and* whole variants:
its speakers use only :data:`UNSEEN_ACCENTS` and :data:`UNSEEN_VARIANTS`, the
``train`` split only the others, so no accent and no variant is shared.
Faces are drawn from separate seed streams per split as well.

Voice sets (:data:`VOICE_SETS`) say which voices a pool draws from:

``espeak``  the first corpora's pools: espeak-ng only, pitch 25-75, rate
            140-215 wpm (the shipped models up to 0.1 trained on it).
``wide``    training speakers from every training engine: espeak-ng (its
            training accents and variants, pitch 15-99, pitch range 20-80, rate
            125-240 wpm) and, for a quarter of them, flite's five voices
            (recorded speakers, pitch within half an octave of the voice's own,
            except ``rms``, whose F0 flite does not let move; rate 130-230
            wpm).  The ``unseen`` pool is the same under both sets, so test
            figures compare across them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "ACCENTS",
    "VARIANTS",
    "TRAIN_ACCENTS",
    "UNSEEN_ACCENTS",
    "TRAIN_VARIANTS",
    "UNSEEN_VARIANTS",
    "SPLITS",
    "VOICE_SETS",
    "FLITE_SHARE",
    "RATE_RANGE",
    "PITCH_RANGE",
    "PAD_RANGE_S",
    "Face",
    "Speaker",
    "speaker_pool",
]

#: The English accents of espeak-ng 1.52 (language part of the voice name).
ACCENTS: tuple[str, ...] = (
    "en-us", "en-gb", "en-gb-x-rp", "en-gb-scotland", "en-gb-x-gbclan", "en-gb-x-gbcwmd", "en-029", "en-us-nyc",
)

#: Voice variants of espeak-ng 1.52 (``voices/!v``), less those that would make
#: bad speech data: ``whisper``/``whisperf``/``caleb`` are unvoiced (voicing 17,
#: 20, 0: no pitch, so nothing like the paper's voiced speakers), ``fast`` is a
#: speed experiment that breaks rate control, and ``Mr serious`` has a space in
#: its name.  99 remain.
VARIANTS: tuple[str, ...] = (
    "Alex", "Alicia", "Andrea", "Andy", "Annie", "AnxiousAndy", "Demonic", "Denis", "Diogo", "Gene", "Gene2",
    "Henrique", "Hugo", "Jacky", "Lee", "Marco", "Mario", "Michael", "Mike", "Nguyen", "Reed", "RicishayMax",
    "RicishayMax2", "RicishayMax3", "Storm", "Tweaky", "UniRobot", "adam", "anika", "anikaRobot", "announcer",
    "antonio", "aunty", "belinda", "benjamin", "boris", "croak", "david", "ed", "edward", "edward2", "f1", "f2",
    "f3", "f4", "f5", "grandma", "grandpa", "gustave", "ian", "iven", "iven2", "iven3", "iven4", "john",
    "kaukovalta", "klatt", "klatt2", "klatt3", "klatt4", "klatt5", "klatt6", "linda", "m1", "m2", "m3", "m4",
    "m5", "m6", "m7", "m8", "marcelo", "max", "michel", "miguel", "mike2", "norbert", "pablo", "paul", "pedro",
    "quincy", "rob", "robert", "robosoft", "robosoft2", "robosoft3", "robosoft4", "robosoft5", "robosoft6",
    "robosoft7", "robosoft8", "sandro", "shelby", "steph", "steph2", "steph3", "travis", "victor", "zac",
)

#: Held-out accents: one from each side of the Atlantic's family of voices.
UNSEEN_ACCENTS: tuple[str, ...] = ("en-029", "en-gb-x-gbcwmd")
TRAIN_ACCENTS: tuple[str, ...] = tuple(a for a in ACCENTS if a not in UNSEEN_ACCENTS)
#: Every fifth variant (in the sorted list above) is held out: 20 of 99, a mix
#: of male, female and character voices.
UNSEEN_VARIANTS: tuple[str, ...] = VARIANTS[2::5]
TRAIN_VARIANTS: tuple[str, ...] = tuple(v for v in VARIANTS if v not in UNSEEN_VARIANTS)

SPLITS: tuple[str, ...] = ("train", "unseen")
VOICE_SETS: tuple[str, ...] = ("espeak", "wide")
#: Share of flite speakers in a ``wide`` training pool.
FLITE_SHARE: float = 0.25
_WIDE_ESPEAK = {"pitch": (15, 99), "pitch_range": (20, 80), "rate": (125.0, 240.0)}
# libespeak-ng 1.52 segfaults on some variants at low pitch with a wide pitch range
# (measured: Demonic at pitch 25 with range 99, or 15 with 80; Annie and rob at 0-20
# with 99); within pitch 15-99 and range 20-80 only Demonic needs a higher floor.
_PITCH_FLOOR = {"Demonic": 30}
_WIDE_FLITE = {"pitch": (10, 90), "pitch_range": (10, 90), "rate": (130.0, 230.0)}

# Some variants lengthen stressed syllables (espeak's stressAdd); their rate is
# raised by this factor so that every speaker's tempo stays within RATE_RANGE.
# Factors: duration of a long sentence relative to the plain voice at 175 wpm
# (measured with espeak-ng 1.52); variants within 10 % need none.
_TEMPO: dict[str, float] = {"Demonic": 1.16, "Alicia": 1.175, "AnxiousAndy": 1.227, "Marco": 1.319}

#: Nominal speaking rate in words per minute (espeak's default is 175).
RATE_RANGE: tuple[int, int] = (140, 215)
#: espeak base pitch (0-99) and pitch range drawn per speaker.
PITCH_RANGE: tuple[int, int] = (25, 75)
INTONATION_RANGE: tuple[int, int] = (25, 80)
#: Seeded silence before and after the speech, seconds.
PAD_RANGE_S: tuple[float, float] = (0.10, 0.30)


def _rgb(c: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(round(float(v))) for v in np.clip(c, 0, 255))  # type: ignore[return-value]


@dataclass(frozen=True)
class Face:
    """What the lip renderer needs to draw one speaker (all sizes relative to the frame).

    Attributes:
        mouth_width: mouth corner-to-corner width at rest, fraction of frame width.
        upper_lip, lower_lip: lip thickness at the centre, fraction of frame height.
        cupid_bow: depth of the upper lip's bow, 0 (flat) .. 1.
        corner_lift: corners up (+) or down (-) at rest, fraction of frame height.
        mouth_y: height of the lip line, fraction of frame height from the top.
        lip_rgb, skin_rgb: colours (rendered as luminance).
        mouth_dark: grey level of the mouth interior.
        teeth_grey: grey level of the teeth.
        jaw: jaw-opening gain (how far the mouth opens on open vowels).
        yaw, roll, pitch: head pose (radians; yaw squeezes one side, pitch thins the lips).
        offset: (dx, dy) of the mouth centre from the frame centre, fraction of the frame.
        scale: overall size factor.
        head_motion: amplitude of the slow head sway, fraction of frame height.
        light_angle: direction the light comes from (radians, 0 = from the left).
        light_strength: skin gradient across the frame, 0 .. 0.5.
        ambient: overall brightness factor.
        texture_seed: seed of the skin's static texture (stubble, pores).
        texture: strength of that texture in grey levels.
        articulation: gain on every articulatory movement (hypo < 1 < hyper).
        rounding: gain on lip rounding and spreading.
        coarticulation: spread of each viseme into its neighbours (> 1 = lazier).
        lead: how far the lips lead the sound, seconds.
        blur: Gaussian blur sigma of the camera, output pixels.
        noise: camera noise sigma, grey levels.
    """

    mouth_width: float = 0.64
    upper_lip: float = 0.11
    lower_lip: float = 0.15
    cupid_bow: float = 0.5
    corner_lift: float = 0.0
    mouth_y: float = 0.50
    lip_rgb: tuple[int, int, int] = (170, 90, 90)
    skin_rgb: tuple[int, int, int] = (220, 175, 150)
    mouth_dark: int = 30
    teeth_grey: int = 210
    jaw: float = 1.0
    yaw: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    offset: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0
    head_motion: float = 0.015
    light_angle: float = 0.0
    light_strength: float = 0.2
    ambient: float = 1.0
    texture_seed: int = 0
    texture: float = 4.0
    articulation: float = 1.0
    rounding: float = 1.0
    coarticulation: float = 1.0
    lead: float = 0.02
    blur: float = 0.6
    noise: float = 2.5

    @classmethod
    def random(cls, rng: np.random.Generator) -> Face:
        """A plausible face drawn from ``rng`` (skin tones from dark to light)."""
        u = rng.uniform
        tone = u(0.0, 1.0)  # 0 = dark skin, 1 = light
        skin = np.array([95, 60, 42]) + tone * np.array([150, 140, 125]) + rng.normal(0, 8, 3)
        # Lips are redder and darker than the skin, more so on light skin.
        lip = skin * np.array([0.82, 0.58, 0.60]) * u(0.85, 1.05) + rng.normal(0, 6, 3)
        return cls(
            mouth_width=u(0.55, 0.74),
            upper_lip=u(0.08, 0.15),
            lower_lip=u(0.12, 0.20),
            cupid_bow=u(0.1, 1.0),
            corner_lift=u(-0.025, 0.025),
            mouth_y=u(0.44, 0.54),
            lip_rgb=_rgb(lip),
            skin_rgb=_rgb(skin),
            mouth_dark=int(u(12, 50)),
            teeth_grey=int(u(170, 235)),
            jaw=u(0.75, 1.25),
            yaw=u(-0.35, 0.35),
            roll=u(-0.08, 0.08),
            pitch=u(-0.2, 0.2),
            offset=(u(-0.05, 0.05), u(-0.05, 0.05)),
            scale=u(0.9, 1.1),
            head_motion=u(0.005, 0.025),
            light_angle=u(0, 2 * np.pi),
            light_strength=u(0.05, 0.4),
            ambient=u(0.75, 1.1),
            texture_seed=int(rng.integers(2**31)),
            texture=u(1.0, 8.0),
            articulation=u(0.75, 1.25),
            rounding=u(0.7, 1.3),
            coarticulation=u(0.75, 1.4),
            lead=u(0.0, 0.04),
            blur=u(0.3, 1.0),
            noise=u(1.0, 4.0),
        )


@dataclass(frozen=True)
class Speaker:
    """One synthetic speaker: espeak voice settings and a face.

    Attributes:
        id: stable name, ``<split>-<seed>``.
        accent: one of :data:`ACCENTS`.
        variant: one of :data:`VARIANTS`.
        pitch: espeak base pitch 0-99.
        rate: espeak rate (words per minute) after the variant's tempo correction.
        pitch_range: espeak pitch range 0-99 (intonation).
        face: what the lip renderer draws.
        engine: the speech engine (:data:`navir_avsr.speech.engines.ENGINES`); for
            ``flite`` and ``festival`` ``variant`` is the engine's voice name and
            ``accent`` the voice's own accent.
    """

    id: str
    accent: str
    variant: str
    pitch: int
    rate: int
    pitch_range: int
    face: Face
    engine: str = "espeak"

    @property
    def voice(self) -> str:
        """The voice's name: ``"en-gb-scotland+m3"`` for espeak, ``"flite:slt"`` for other engines."""
        if self.engine == "espeak":
            return f"{self.accent}+{self.variant}"
        return f"{self.engine}:{self.variant}"

    @classmethod
    def from_seed(cls, seed: int, split: str = "train") -> Speaker:
        """The speaker of ``seed`` in ``split`` (deterministic; splits share no accent or variant).

        Raises:
            ValueError: an unknown split or a negative seed.
        """
        if split not in SPLITS:
            raise ValueError(f"unknown speaker split {split!r}; expected one of {SPLITS}")
        if seed < 0:
            raise ValueError(f"speaker seed must be >= 0, got {seed}")
        accents, variants = (TRAIN_ACCENTS, TRAIN_VARIANTS) if split == "train" else (UNSEEN_ACCENTS, UNSEEN_VARIANTS)
        rng = np.random.default_rng([int(seed), SPLITS.index(split), 0x5EA7])
        accent = accents[int(rng.integers(len(accents)))]
        variant = variants[int(rng.integers(len(variants)))]
        wpm = rng.uniform(*RATE_RANGE)
        return cls(
            id=f"{split}-{seed}",
            accent=accent,
            variant=variant,
            pitch=int(rng.integers(PITCH_RANGE[0], PITCH_RANGE[1] + 1)),
            rate=int(round(wpm * _TEMPO.get(variant, 1.0))),
            pitch_range=int(rng.integers(INTONATION_RANGE[0], INTONATION_RANGE[1] + 1)),
            face=Face.random(rng),
        )


    @classmethod
    def wide(cls, seed: int) -> Speaker:
        """The training speaker of ``seed`` in the ``wide`` voice set (deterministic)."""
        from .flite import FLITE_VOICES

        if seed < 0:
            raise ValueError(f"speaker seed must be >= 0, got {seed}")
        rng = np.random.default_rng([int(seed), 0, 0x3EDE])
        if rng.random() < FLITE_SHARE:
            engine, accent, variant, ranges = ("flite", "en-us", FLITE_VOICES[int(rng.integers(len(FLITE_VOICES)))],
                                               _WIDE_FLITE)
            tempo = 1.0
        else:
            engine, ranges = "espeak", _WIDE_ESPEAK
            accent = TRAIN_ACCENTS[int(rng.integers(len(TRAIN_ACCENTS)))]
            variant = TRAIN_VARIANTS[int(rng.integers(len(TRAIN_VARIANTS)))]
            tempo = _TEMPO.get(variant, 1.0)
        wpm = rng.uniform(*ranges["rate"])
        pitch = int(rng.integers(ranges["pitch"][0], ranges["pitch"][1] + 1))
        return cls(
            id=f"train-{seed}",
            accent=accent,
            variant=variant,
            pitch=max(pitch, _PITCH_FLOOR.get(variant, 0)),
            rate=int(round(wpm * tempo)),
            pitch_range=int(rng.integers(ranges["pitch_range"][0], ranges["pitch_range"][1] + 1)),
            face=Face.random(rng),
            engine=engine,
        )


def speaker_pool(split: str, n: int, seed: int = 0, voices: str = "espeak") -> list[Speaker]:
    """``n`` distinct speakers of ``split`` from voice set ``voices``, the same for the same arguments.

    Speaker seeds are ``seed * 100000 + i``, so pools of different ``seed`` do
    not overlap (for ``n`` < 100000) and a pool's first speakers do not change
    when ``n`` grows.  The ``unseen`` pool does not depend on ``voices``.

    Raises:
        ValueError: a bad size or an unknown voice set.
    """
    if n < 0:
        raise ValueError(f"pool size must be >= 0, got {n}")
    if n >= 100000:
        raise ValueError("at most 99999 speakers per pool")
    if voices not in VOICE_SETS:
        raise ValueError(f"unknown voice set {voices!r}; expected one of {VOICE_SETS}")
    if split == "train" and voices == "wide":
        return [Speaker.wide(seed * 100000 + i) for i in range(n)]
    return [Speaker.from_seed(seed * 100000 + i, split) for i in range(n)]
