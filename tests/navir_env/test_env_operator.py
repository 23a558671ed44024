"""The operator's in-memory clip cache: its byte bound holds, least recently used clips go first."""

from __future__ import annotations

import numpy as np
import pytest

from navir_avsr.media.clip import Clip
from navir_env.errors import EnvValueError
from navir_env.operator import CLIP_CACHE_BYTES, ClipCache, Operator


def clip(samples: int, frames: int = 10) -> Clip:
    return Clip(np.zeros(samples, np.float32), 16000, np.zeros((frames, 44, 88), np.uint8), 25.0, "move the cup")


class Loads:
    """``load`` callables that count their calls."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def __call__(self, key: str, c: Clip):
        def load() -> Clip:
            self.calls.append(key)
            return c
        return load


def test_cache_never_holds_more_than_its_bound():
    rng = np.random.default_rng(0)
    clips = {f"c{i}": clip(int(rng.integers(1000, 60_000)), int(rng.integers(5, 100))) for i in range(60)}
    bound = 1_000_000
    cache = ClipCache(bound)
    loads = Loads()
    for key in rng.choice(list(clips), 400):
        got = cache.get(str(key), loads(str(key), clips[str(key)]))
        assert got is clips[str(key)]
        held = [k for k in clips if k in cache]
        assert cache.nbytes == sum(ClipCache.size_of(clips[k]) for k in held) <= bound
        assert len(cache) == len(held)
    assert cache.evictions > 0  # it did fill, so the bound was what held it
    assert len(loads.calls) - len(cache) == cache.evictions


def test_cache_drops_the_least_recently_used_and_a_hit_does_not_load():
    a, b, c = clip(10_000), clip(10_000), clip(10_000)
    size = ClipCache.size_of(a)
    cache = ClipCache(2 * size)
    loads = Loads()
    cache.get("a", loads("a", a))
    cache.get("b", loads("b", b))
    assert cache.get("a", loads("a", a)) is a  # a hit: now the most recent
    assert loads.calls == ["a", "b"]
    cache.get("c", loads("c", c))
    assert "a" in cache and "c" in cache and "b" not in cache
    assert (len(cache), cache.nbytes, cache.evictions) == (2, 2 * size, 1)


def test_a_clip_bigger_than_the_bound_is_served_not_kept():
    small, big = clip(1000), clip(100_000)
    cache = ClipCache(ClipCache.size_of(small))
    cache.get("small", lambda: small)
    assert cache.get("big", lambda: big) is big
    assert len(cache) == 0 and cache.nbytes == 0 and cache.evictions == 2
    nothing = ClipCache(0)
    assert nothing.get("small", lambda: small) is small and len(nothing) == 0


@pytest.mark.parametrize("bad", [-1, 1.5, True, "32"])
def test_cache_refuses_a_bad_bound(bad):
    with pytest.raises(EnvValueError, match="max_bytes"):
        ClipCache(bad)


def test_operator_keeps_its_clean_clips_within_its_bound():
    from navir_avsr.lang.grammar import NAVIR

    assert Operator().clip_cache.max_bytes == CLIP_CACHE_BYTES
    bound = 3 * 300_000  # about three synthesised clips
    op = Operator(memory_bytes=bound)
    rng = np.random.default_rng(1)
    sentences = sorted(NAVIR.sentences)[:6]
    for s in sentences:
        op.say(s, rng)
        assert op.clip_cache.nbytes <= bound
    assert op.clip_cache.evictions > 0 and 0 < len(op.clip_cache) < len(sentences)
    again = op.clean_clip(sentences[-1], 0)
    assert op.clean_clip(sentences[-1], 0) is again  # served from memory
