"""The command languages: every sentence parses, the trie agrees with the sentence list."""

import pytest

from navir_avsr.lang import grammar as g


def test_navir_size_matches_the_paper():
    # Paper Section IV-B: 183 distinct commands from about 39 words, five categories.
    assert len(g.SENTENCES) == 183
    assert len(g.VOCABULARY) == 39
    assert {c.verb for c in g.COMMANDS} == set(g.VERBS)


@pytest.mark.parametrize("sentence", g.SENTENCES)
def test_every_sentence_round_trips(sentence):
    command = g.parse(sentence)
    assert sentence in g.sentences_for(command)
    assert g.NAVIR.is_complete(sentence.split())
    # Commands are well formed for their verb.
    if command.verb in ("move", "place"):
        assert command.object in g.OBJECTS and command.location in g.CONTAINERS
    elif command.verb in ("pick", "rotate"):
        assert command.object in g.OBJECTS and command.location is None
    else:
        assert (command.object is None) != (command.location is None)


def test_synonyms_share_a_command():
    assert g.parse("move the blue cube into the box") == g.parse("bring the blue cube into the box")
    assert g.parse("grab the mouse") == g.parse("pick up the mouse") == g.Command("pick", "mouse")
    assert g.parse("return to home") == g.parse("go home") == g.Command("goto", location="home")
    assert g.parse("move up") == g.Command("goto", location="up")
    assert g.parse("spin the battery clockwise") == g.Command("rotate", "battery")
    assert g.parse("move the blue cube into the box") != g.parse("put the blue cube in the box")


def test_every_command_has_several_phrasings_and_sentences_map_uniquely():
    seen = {}
    for c in g.COMMANDS:
        phrasings = g.sentences_for(c)
        assert len(phrasings) >= 2, c
        for s in phrasings:
            assert s not in seen
            seen[s] = c
    assert len(seen) == len(g.SENTENCES)


def test_unknown_word_is_named():
    with pytest.raises(g.GrammarError, match="'wrench'"):
        g.parse("grab the wrench")


def test_ungrammatical_sentence_names_the_word():
    with pytest.raises(g.GrammarError, match="'box' cannot follow 'grab the'"):
        g.parse("grab the box")
    with pytest.raises(g.GrammarError, match="incomplete"):
        g.parse("move the blue cube into")
    with pytest.raises(g.GrammarError):
        g.parse("")


def test_trie_next_words_are_exactly_the_continuations():
    for prefix_len in range(0, g.NAVIR.max_words):
        prefixes = {tuple(s.split()[:prefix_len]) for s in g.SENTENCES if len(s.split()) > prefix_len}
        for prefix in prefixes:
            expected = {s.split()[prefix_len] for s in g.SENTENCES
                        if tuple(s.split()[:prefix_len]) == prefix and len(s.split()) > prefix_len}
            assert set(g.NAVIR.next_words(prefix)) == expected
    assert g.NAVIR.next_words(("grab", "the", "box")) == ()
    assert set(g.NAVIR.next_words(("go",))) == {"above", "to", "home", "up"}


def test_completions_are_shortest_first_and_valid():
    comps = list(g.NAVIR.completions(("go",)))
    assert comps[0] in (("go", "home"), ("go", "up"))
    assert all(g.NAVIR.is_complete(c) for c in comps)
    assert len(comps) == sum(s.startswith("go ") for s in g.SENTENCES)
    assert list(g.NAVIR.completions(("grab", "box"))) == []


def test_grid_grammar():
    assert len(g.GRID) == 4 * 4 * 4 * 25 * 10 * 4 == 64000
    assert "w" not in g.GRID.vocabulary
    assert g.GRID.validate("set blue with h seven again") == ["set", "blue", "with", "h", "seven", "again"]
    assert g.GRID.next_words(["bin", "blue"]) == ("at", "by", "in", "with")
    with pytest.raises(g.GrammarError, match="'blue' cannot follow"):
        g.GRID.validate("blue set with h seven again")
    with pytest.raises(g.GrammarError, match="'w'"):
        g.GRID.validate("set blue with w seven again")
    assert g.GRID.is_complete("lay red at a zero now".split())
    assert not g.GRID.is_complete("lay red at a zero".split())


def test_command_rejects_unknown_symbols():
    with pytest.raises(g.GrammarError, match="unknown object"):
        g.Command("pick", "wrench")
    with pytest.raises(g.GrammarError, match="unknown verb"):
        g.Command("dance")
    c = g.Command("move", "mouse", "bin")
    assert g.Command.from_dict(c.to_dict()) == c
