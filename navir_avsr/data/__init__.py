"""Corpora: the synthetic NAVIR corpus, GRID, folder corpora of users' own recordings.

:mod:`.corpus` (the synthetic corpus: speakers x sentences, cached clips),
:mod:`.export` (write a split as files), :mod:`.grid` (GRID's layout and lip
cropper), :mod:`.folder` (the folder-corpus layout), :mod:`.importer`
(``navir corpus import``), :mod:`.record` (guided capture), :mod:`.corpora`
(the ``ClipCorpus`` protocol every trainer and evaluator reads), :mod:`.workers`
(process pools whose workers die with their parent; ``navir eval`` uses it too).  Built on
:mod:`navir_avsr.speech` (synthesis), :mod:`navir_avsr.media` and
:mod:`navir_avsr.lang`; never on the recognizer.
"""
