"""The command language: the NAVIR and GRID grammars, ``Command`` and its sentences.

The bottom layer of the flow with :mod:`navir_avsr.media`; imports nothing else of navir.
"""

from .grammar import COMMANDS, GRID, NAVIR, VERBS, Command, Grammar, GrammarError, parse, sentences_for

__all__ = ["Command", "Grammar", "GrammarError", "NAVIR", "GRID", "COMMANDS", "VERBS", "parse", "sentences_for"]
