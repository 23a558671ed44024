"""NavirCellEnv's documentation has gymnasium's sections, and the facts it states are the code's."""

import re

import numpy as np

from navir_env import MAX_EPISODE_STEPS
from navir_env.env import NavirCellEnv
from navir_env.scene import OBJECTS

SECTIONS = ("Description", "Action space", "Observation space", "Rewards", "Starting state", "Episode end",
            "Arguments", "Version history")


def test_the_env_docstring_has_gymnasiums_sections_in_order():
    doc = NavirCellEnv.__doc__
    found = re.findall(r"^    ## (.+)$", doc, flags=re.M)
    assert found == list(SECTIONS)


def test_the_facts_the_docstring_states_are_the_codes():
    doc = " ".join(NavirCellEnv.__doc__.split())
    assert f"Truncated after {MAX_EPISODE_STEPS} steps" in doc
    for name in OBJECTS:
        assert name.split("_")[0] in doc  # every object of the cell is named
    def silent(sentence, rng):
        return np.zeros(160, np.float32), np.zeros((2, 44, 88), np.uint8)

    env = NavirCellEnv(snr_db=None, clip_source=silent)
    try:
        assert env.action_space.shape == (5,) and "Box(-1, 1, (5,), float32)" in doc
        assert set(env.observation_space.spaces) == {"robot", "objects", "command"}
        assert set(env.observation_space["command"].spaces) == {"audio", "audio_length", "video", "video_length"}
    finally:
        env.close()
