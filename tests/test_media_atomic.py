"""navir_avsr.media.atomic: the one atomic-write helper (readers see the old file or the whole new one)."""

from __future__ import annotations

import pytest

import navir_avsr.media as media
import navir_avsr.media.clip as clip
from navir_avsr.media.atomic import AtomicFile, atomic_write


def test_atomic_write_replaces_the_file_only_when_complete(tmp_path):
    p = tmp_path / "a.json"
    p.write_text("old")
    seen = []

    def write(tmp):
        seen.append(tmp)
        assert tmp.parent == tmp_path and tmp.name.startswith(".a.json.") and tmp.suffix == ".tmp"
        tmp.write_text("new")
        assert p.read_text() == "old"  # not yet visible under the target name

    assert atomic_write(p, write) is None
    assert p.read_text() == "new" and sorted(x.name for x in tmp_path.iterdir()) == ["a.json"]

    def fail(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(p, fail)
    assert p.read_text() == "new" and sorted(x.name for x in tmp_path.iterdir()) == ["a.json"]


def test_atomic_file_streams_then_commits_or_discards(tmp_path):
    p = tmp_path / "v.bin"
    f, g = AtomicFile(p), AtomicFile(p)
    assert f.tmp != g.tmp  # two writers of one target never share a temporary file
    f.tmp.write_bytes(b"1")
    assert not p.exists() and f.commit() == p and p.read_bytes() == b"1"
    assert f.commit() == p  # a second call is a no-op
    g.tmp.write_bytes(b"2")
    g.discard()
    assert p.read_bytes() == b"1" and not g.tmp.exists()
    with pytest.raises(KeyError):
        with AtomicFile(p) as h:
            h.tmp.write_bytes(b"3")
            raise KeyError("stop")
    assert p.read_bytes() == b"1" and sorted(x.name for x in tmp_path.iterdir()) == ["v.bin"]


def test_one_helper_re_exported():
    assert clip.atomic_write is atomic_write and media.atomic_write is atomic_write and media.AtomicFile is AtomicFile


def test_a_temporary_is_stale_only_when_its_writer_is_gone(tmp_path):
    import os
    import subprocess
    import sys
    import time

    from navir_avsr.media.atomic import (
        STALE_TEMPORARY_AGE_S,
        is_stale_temporary,
        remove_stale_temporaries,
        temporary_owner,
    )

    assert temporary_owner(AtomicFile(tmp_path / "a.npz").tmp) == os.getpid()
    assert temporary_owner(".a.npz.123.456.tmp") == 123  # an all-digit token is not taken for the PID
    assert temporary_owner(".a.npz.123.tmp") == 123 and temporary_owner(".a.npz.tmp") is None
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    try:
        alive = tmp_path / f".b.npz.{child.pid}.7f00ab.tmp"
        alive.write_bytes(b"")
        os.utime(alive, (time.time() - 10 * STALE_TEMPORARY_AGE_S,) * 2)
        assert not is_stale_temporary(alive)  # a live writer's, however old
    finally:
        child.communicate(b"")
    assert is_stale_temporary(alive)  # its writer has exited
    anonymous = tmp_path / ".c.npz.tmp"
    anonymous.write_bytes(b"")
    assert not is_stale_temporary(anonymous)
    assert is_stale_temporary(anonymous, now=time.time() + STALE_TEMPORARY_AGE_S + 1)
    assert not is_stale_temporary(tmp_path / ".gone.npz.1.2.tmp")  # missing: nothing to remove
    assert remove_stale_temporaries(tmp_path) == [alive] and not alive.exists() and anonymous.exists()
    assert remove_stale_temporaries(tmp_path / "no-such-folder") == []
