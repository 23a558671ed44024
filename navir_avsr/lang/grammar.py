"""The command languages: NAVIR robot commands and the GRID grammar.

Everything that depends on the NAVIR word lists (sentence enumeration, the
vocabulary the recognizer emits, the one-hot spaces of the environment, the
docs table) is generated from the phrase tables below, so a synonym added here
reaches every consumer.

A sentence is a lower-case string of vocabulary words separated by single
spaces.  Each NAVIR sentence maps to exactly one :class:`Command`; synonymous
phrasings map to the same command, so *command accuracy* compares commands and
*word error rate* compares words.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property

from navir_avsr.errors import NavirError

__all__ = [
    "VERBS",
    "OBJECTS",
    "CONTAINERS",
    "POSES",
    "LOCATIONS",
    "Command",
    "Grammar",
    "GrammarError",
    "check_verbs",
    "NAVIR",
    "GRID",
    "GRAMMARS",
    "grammar_named",
    "same_command",
    "grammar_key",
    "SENTENCES",
    "COMMANDS",
    "VOCABULARY",
    "parse",
    "sentences_for",
    "tokenize",
]

# --- semantic symbols -------------------------------------------------------
# Canonical names used by the environment (scene bodies), the one-hot spaces
# and the success checks.  The spoken words for each live in the tables below.
VERBS: tuple[str, ...] = ("move", "pick", "place", "goto", "rotate")
OBJECTS: tuple[str, ...] = ("blue_cube", "yellow_cube", "green_cube", "white_ball", "mouse", "battery")
CONTAINERS: tuple[str, ...] = ("box", "bin")
POSES: tuple[str, ...] = ("home", "up", "ready")
LOCATIONS: tuple[str, ...] = CONTAINERS + POSES

# --- spoken forms -------------------------------------------------------------
OBJECT_WORDS: Mapping[str, str] = {
    "blue_cube": "blue cube",
    "yellow_cube": "yellow cube",
    "green_cube": "green cube",
    "white_ball": "white ball",
    "mouse": "mouse",
    "battery": "battery",
}
CONTAINER_WORDS: Mapping[str, str] = {"box": "box", "bin": "bin"}

# Synonymous phrasings per verb.  "{o}" is an object, "{c}" a container.
MOVE_PHRASES = tuple(f"{v} the {{o}} into the {{c}}" for v in ("move", "transfer", "relocate", "shift", "bring"))
PLACE_PHRASES = tuple(f"{v} the {{o}} in the {{c}}" for v in ("put", "place", "drop"))
PICK_PHRASES = ("pick up the {o}", "grab the {o}", "lift the {o}", "take the {o}")
ROTATE_PHRASES = tuple(f"{v} the {{o}} clockwise" for v in ("rotate", "spin", "turn", "twist"))
# Go-to targets: an object or a container ("{t}"), or a named pose.
GOTO_PHRASES = ("go above the {t}", "hover above the {t}", "go to the {t}", "reach the {t}")
POSE_PHRASES: Mapping[str, tuple[str, ...]] = {
    "home": ("return to home", "go to home", "go home"),
    "up": ("go up", "move up"),
    "ready": ("go to ready", "return to ready"),
}


class GrammarError(NavirError, ValueError):
    """A sentence that is not in the grammar, or a word that is not in its vocabulary."""


def check_verbs(verbs: Iterable[str]) -> tuple[str, ...]:
    """``verbs`` as a tuple, checked: a non-empty selection of :data:`VERBS` (the one home of this check).

    Raises:
        ValueError: no verbs, or a name not in :data:`VERBS` (the message lists the unknown ones).
    """
    verbs = tuple(verbs)
    unknown = [v for v in verbs if v not in VERBS]
    if unknown or not verbs:
        raise ValueError(f"unknown verbs {unknown}; expected a non-empty subset of {VERBS}")
    return verbs


@dataclass(frozen=True)
class Command:
    """The meaning of a NAVIR sentence.

    Attributes:
        verb: one of :data:`VERBS`.
        object: one of :data:`OBJECTS`, or ``None`` (go-to a container or a pose).
        location: one of :data:`LOCATIONS`, or ``None`` (pick up, rotate, go-to an object).
    """

    verb: str
    object: str | None = None
    location: str | None = None

    def __post_init__(self) -> None:
        if self.verb not in VERBS:
            raise GrammarError(f"unknown verb {self.verb!r}; expected one of {VERBS}")
        if self.object is not None and self.object not in OBJECTS:
            raise GrammarError(f"unknown object {self.object!r}; expected one of {OBJECTS}")
        if self.location is not None and self.location not in LOCATIONS:
            raise GrammarError(f"unknown location {self.location!r}; expected one of {LOCATIONS}")

    def to_dict(self) -> dict[str, str | None]:
        return {"verb": self.verb, "object": self.object, "location": self.location}

    @classmethod
    def from_dict(cls, d: Mapping[str, str | None]) -> Command:
        return cls(d["verb"], d.get("object"), d.get("location"))

    def __str__(self) -> str:
        parts = [self.verb] + [p for p in (self.object, self.location) if p is not None]
        return "(" + ", ".join(parts) + ")"


def _navir_sentences() -> dict[str, Command]:
    table: dict[str, Command] = {}

    def add(sentence: str, command: Command) -> None:
        if sentence in table and table[sentence] != command:
            raise AssertionError(f"ambiguous sentence {sentence!r}")
        table[sentence] = command

    for phrase, obj, cont in itertools.product(MOVE_PHRASES, OBJECTS, CONTAINERS):
        add(phrase.format(o=OBJECT_WORDS[obj], c=CONTAINER_WORDS[cont]), Command("move", obj, cont))
    for phrase, obj in itertools.product(PICK_PHRASES, OBJECTS):
        add(phrase.format(o=OBJECT_WORDS[obj]), Command("pick", obj))
    for phrase, obj, cont in itertools.product(PLACE_PHRASES, OBJECTS, CONTAINERS):
        add(phrase.format(o=OBJECT_WORDS[obj], c=CONTAINER_WORDS[cont]), Command("place", obj, cont))
    for phrase in GOTO_PHRASES:
        for obj in OBJECTS:
            add(phrase.format(t=OBJECT_WORDS[obj]), Command("goto", obj))
        for cont in CONTAINERS:
            add(phrase.format(t=CONTAINER_WORDS[cont]), Command("goto", location=cont))
    for pose, phrases in POSE_PHRASES.items():
        for phrase in phrases:
            add(phrase, Command("goto", location=pose))
    for phrase, obj in itertools.product(ROTATE_PHRASES, OBJECTS):
        add(phrase.format(o=OBJECT_WORDS[obj]), Command("rotate", obj))
    return table


# --- GRID ---------------------------------------------------------------------
GRID_SLOTS: tuple[tuple[str, ...], ...] = (
    ("bin", "lay", "place", "set"),
    ("blue", "green", "red", "white"),
    ("at", "by", "in", "with"),
    tuple(c for c in "abcdefghijklmnopqrstuvxyz"),  # GRID has no "w"
    ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine"),
    ("again", "now", "please", "soon"),
)


class _TrieNode:
    __slots__ = ("children", "terminal")

    def __init__(self) -> None:
        self.children: dict[str, _TrieNode] = {}
        self.terminal = False


class Grammar:
    """A finite language given as a set of sentences, with a prefix trie.

    Args:
        name: a label for error messages.
        sentences: every legal sentence (space-separated words).
        slots: for a product grammar such as GRID, the word choices per
            position; membership and next-word queries then need no
            enumeration of the (64 000-sentence) language.
    """

    def __init__(self, name: str, sentences: Iterable[str] | None = None, slots: Sequence[Sequence[str]] | None = None):
        if (sentences is None) == (slots is None):
            raise ValueError("give exactly one of sentences or slots")
        self.name = name
        self._slots = tuple(tuple(s) for s in slots) if slots is not None else None
        self._sentences = tuple(dict.fromkeys(sentences)) if sentences is not None else None
        self._root = _TrieNode()
        if self._sentences is not None:
            for sentence in self._sentences:
                node = self._root
                for word in sentence.split():
                    node = node.children.setdefault(word, _TrieNode())
                node.terminal = True

    # -- vocabulary ----------------------------------------------------------
    @cached_property
    def vocabulary(self) -> tuple[str, ...]:
        """Every word of the language, in first-use order (stable across runs)."""
        if self._slots is not None:
            return tuple(dict.fromkeys(w for slot in self._slots for w in slot))
        return tuple(dict.fromkeys(w for s in self._sentences for w in s.split()))

    @cached_property
    def sentences(self) -> tuple[str, ...]:
        if self._sentences is not None:
            return self._sentences
        return tuple(" ".join(ws) for ws in itertools.product(*self._slots))

    @cached_property
    def max_words(self) -> int:
        if self._slots is not None:
            return len(self._slots)
        return max(len(s.split()) for s in self._sentences)

    def __len__(self) -> int:
        if self._slots is not None:
            n = 1
            for slot in self._slots:
                n *= len(slot)
            return n
        return len(self._sentences)

    # -- queries -------------------------------------------------------------
    def tokenize(self, sentence: str) -> list[str]:
        """Split a sentence into words, checking each against the vocabulary.

        Raises:
            GrammarError: naming the first word not in the vocabulary.
        """
        words = sentence.lower().split()
        if not words:
            raise GrammarError(f"empty sentence for the {self.name} grammar")
        vocab = set(self.vocabulary)
        for w in words:
            if w not in vocab:
                raise GrammarError(f"unknown word {w!r} in {sentence!r} ({self.name} vocabulary)")
        return words

    def next_words(self, prefix: Sequence[str]) -> tuple[str, ...]:
        """Words that may legally follow ``prefix`` (empty if none or if ``prefix`` is no prefix)."""
        if self._slots is not None:
            if len(prefix) >= len(self._slots) or any(w not in self._slots[i] for i, w in enumerate(prefix)):
                return ()
            return self._slots[len(prefix)]
        node = self._node(prefix)
        return tuple(node.children) if node is not None else ()

    def is_prefix(self, prefix: Sequence[str]) -> bool:
        if self._slots is not None:
            return len(prefix) <= len(self._slots) and all(w in self._slots[i] for i, w in enumerate(prefix))
        return self._node(prefix) is not None

    def is_complete(self, words: Sequence[str]) -> bool:
        """True if ``words`` is a whole sentence of the language."""
        if self._slots is not None:
            return len(words) == len(self._slots) and self.is_prefix(words)
        node = self._node(words)
        return node is not None and node.terminal

    def completions(self, prefix: Sequence[str]) -> Iterator[tuple[str, ...]]:
        """All sentences starting with ``prefix``, shortest first (as word tuples)."""
        if not self.is_prefix(prefix):
            return iter(())
        if self._slots is not None:
            rest = self._slots[len(prefix):]
            return (tuple(prefix) + tail for tail in itertools.product(*rest))
        out: list[tuple[str, ...]] = []
        stack = [(self._node(prefix), tuple(prefix))]
        while stack:
            node, words = stack.pop()
            if node.terminal:
                out.append(words)
            for w, child in node.children.items():
                stack.append((child, words + (w,)))
        out.sort(key=lambda ws: (len(ws), ws))
        return iter(out)

    def validate(self, sentence: str) -> list[str]:
        """Tokenize and check that the sentence is in the language.

        Raises:
            GrammarError: naming the unknown word, or the first word at which the
            sentence leaves the language.
        """
        words = self.tokenize(sentence)
        for i in range(1, len(words) + 1):
            if not self.is_prefix(words[:i]):
                raise GrammarError(
                    f"{sentence!r} is not a {self.name} sentence: {words[i - 1]!r} cannot follow "
                    f"{' '.join(words[:i - 1]) or '<start>'!r}"
                )
        if not self.is_complete(words):
            raise GrammarError(f"{sentence!r} is an incomplete {self.name} sentence")
        return words

    def _node(self, prefix: Sequence[str]) -> _TrieNode | None:
        node = self._root
        for w in prefix:
            node = node.children.get(w)
            if node is None:
                return None
        return node


_NAVIR_TABLE = _navir_sentences()
NAVIR = Grammar("NAVIR", sentences=_NAVIR_TABLE)
GRID = Grammar("GRID", slots=GRID_SLOTS)

#: The grammars a model file or a corpus may name, by the key they record (``config["grammar"]``).
GRAMMARS: Mapping[str, Grammar] = {"navir": NAVIR, "grid": GRID}

SENTENCES: tuple[str, ...] = NAVIR.sentences
VOCABULARY: tuple[str, ...] = NAVIR.vocabulary
COMMANDS: tuple[Command, ...] = tuple(dict.fromkeys(_NAVIR_TABLE.values()))


def tokenize(sentence: str) -> list[str]:
    """Split a NAVIR sentence into words; unknown words raise :class:`GrammarError`."""
    return NAVIR.tokenize(sentence)


def parse(sentence: str) -> Command:
    """The :class:`Command` of a NAVIR sentence.

    Raises:
        GrammarError: for an unknown word (named) or an ungrammatical sentence.
    """
    words = NAVIR.validate(sentence)
    return _NAVIR_TABLE[" ".join(words)]


def sentences_for(command: Command) -> list[str]:
    """Every phrasing of ``command``, in grammar order."""
    out = [s for s, c in _NAVIR_TABLE.items() if c == command]
    if not out:
        raise GrammarError(f"no sentence expresses {command}")
    return out


def grammar_named(key: str) -> Grammar:
    """The grammar a model file or corpus records as ``key`` (``navir``, ``grid``; case-insensitive).

    Raises:
        GrammarError: an unknown key.
    """
    g = GRAMMARS.get(str(key).lower())
    if g is None:
        raise GrammarError(f"unknown grammar {key!r}; expected one of {', '.join(GRAMMARS)}")
    return g


def grammar_key(grammar: Grammar) -> str:
    """The key :func:`grammar_named` maps back to ``grammar``.

    Raises:
        GrammarError: a grammar that is not one of :data:`GRAMMARS` (it could not be named in a model file).
    """
    for key, g in GRAMMARS.items():
        if g is grammar:
            return key
    raise GrammarError(f"the {grammar.name} grammar is not one of {', '.join(GRAMMARS)}")


def same_command(grammar: Grammar, hypothesis: str | None, reference: str) -> bool:
    """Whether ``hypothesis`` asks for what ``reference`` does: the same :class:`Command` under NAVIR
    (synonymous phrasings count as right), the same sentence word for word under any other grammar.

    ``None``, an empty or an ungrammatical hypothesis is never right.
    """
    if not hypothesis:
        return False
    if grammar is not NAVIR:
        return hypothesis.split() == reference.split()
    try:
        return parse(hypothesis) == parse(reference)
    except GrammarError:
        return False
