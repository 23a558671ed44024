"""What an operator says that is not a command: sentences outside the NAVIR language.

Talk on a shop floor that a listener must not turn into a command: questions about the cell,
remarks to a colleague, half-commands ("put it back"), numbers and greetings. Many use the
command words themselves ("where did the red cube go", "the battery is in the box"), which is
what makes them hard: a recognizer that only knows the commands will hear the nearest one.

:func:`chatter` returns a fixed, seeded list for a split:

* ``train``: spoken by the training voices, for a model to learn that they are not commands
  (``navir avsr train --chatter-p``: its words outside the NAVIR vocabulary are the filler
  token, :data:`~navir_avsr.model.decode.FILLER`);
* ``dev``: to tune on, with voices of neither training nor test;
* ``test``: to measure false acceptance on (``bench/listen.py``, with the unseen speakers).

No two lists share a sentence, and no sentence of any is in :data:`~.grammar.NAVIR`.
"""

from __future__ import annotations

import functools
import itertools
import random

from .grammar import NAVIR, Grammar, GrammarError

__all__ = ["CHATTER_SPLITS", "chatter", "chatter_grammar"]

#: The splits :func:`chatter` serves.
CHATTER_SPLITS: tuple[str, ...] = ("train", "dev", "test")

_THINGS = ("the red cube", "the blue cube", "the green cube", "the yellow cube", "the white ball", "the mouse",
           "the battery", "the box", "the bin", "the robot", "the gripper", "the camera", "the conveyor",
           "the pallet", "the screwdriver", "the laptop", "the door", "the light", "the coffee", "my phone")
_PLACES = ("on the table", "in the box", "in the bin", "by the window", "next to the robot", "on the floor",
           "behind the screen", "in the workshop", "at the station", "under the bench")
_TEMPLATES = (
    "where is {t}", "where did {t} go", "have you seen {t}", "{t} is {p}", "i left {t} {p}",
    "can you check {t}", "is {t} still {p}", "somebody moved {t}", "we need a new {n}",
    "the {n} looks broken", "do not touch {t}", "who put {t} {p}", "{t} is not working today",
    "bring me the {n} later", "i think {t} is charging", "the {n} is too heavy", "is that {t}",
    "what colour is {t}", "how many cubes are {p}", "put it back {p}", "leave {t} {p}",
)
_PLAIN = (
    "good morning everyone", "hello there", "how are you today", "what time is it", "see you tomorrow",
    "thanks a lot", "the shift ends at five", "is the coffee machine working", "turn the music down please",
    "can you hear me", "one two three four", "testing testing", "the meeting is at noon", "lunch is ready",
    "open the door please", "close the window", "stop the conveyor", "the alarm went off again",
    "call the supervisor", "we are behind schedule", "check the pressure gauge", "the forklift is outside",
    "wait a second", "hold on", "never mind", "not now", "okay that is fine", "let me think",
    "this is taking too long", "the printer is out of paper", "did you restart the machine",
    "the robot is very slow today", "who is on the night shift", "my hands are cold",
    "the floor is wet over there", "please wear your gloves", "the delivery came early",
    "we ran out of boxes", "the sensor needs cleaning", "it is too loud in here",
)


def _nouns() -> tuple[str, ...]:
    return tuple(t.split(" ", 1)[1] for t in _THINGS if t.startswith("the "))


@functools.cache
def _all() -> tuple[str, ...]:
    out = set(_PLAIN)
    for tpl in _TEMPLATES:
        for t, p, n in itertools.product(_THINGS, _PLACES, _nouns()):
            out.add(tpl.format(t=t, p=p, n=n))
    grammar_sentences = set(NAVIR.sentences)
    return tuple(sorted(s for s in out if s not in grammar_sentences))


def chatter(split: str, n: int | None = None, seed: int = 0) -> tuple[str, ...]:
    """``n`` sentences (all when None) of the ``split`` (one of :data:`CHATTER_SPLITS`), in a seeded order.

    Raises:
        ValueError: an unknown split, or ``n`` negative or more than the split holds.
    """
    if split not in CHATTER_SPLITS:
        raise ValueError(f"split must be one of {CHATTER_SPLITS}, got {split!r}")
    every = _all()
    # In sorted order, of every five sentences three are train, one dev, one test: disjoint and alike.
    part = {"train": (0, 1, 2), "dev": (3,), "test": (4,)}[split]
    pool = [s for i, s in enumerate(every) if i % 5 in part]
    if n is not None and not 0 <= n <= len(pool):
        raise ValueError(f"the {split} chatter holds {len(pool)} sentences; asked for {n}")
    random.Random(f"navir-chatter-{split}-{seed}").shuffle(pool)
    return tuple(pool if n is None else pool[:n])


def chatter_grammar(sentences: tuple[str, ...] | list[str]) -> Grammar:
    """A :class:`~.grammar.Grammar` of ``sentences``, for speaking them (``navir_avsr.speech.synth.speak``).

    Raises:
        GrammarError: one of them is a NAVIR sentence (chatter must not be a command).
    """
    commands = set(NAVIR.sentences)
    bad = [s for s in sentences if s in commands]
    if bad:
        raise GrammarError(f"{bad[0]!r} is a NAVIR command, not chatter")
    return Grammar("chatter", tuple(sentences))
