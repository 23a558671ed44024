"""navir_avsr.runtime.atomic: the one atomic-write helper (readers see the old file or the whole new one)."""

from __future__ import annotations

import json

import pytest

import navir_avsr.media as media
import navir_avsr.media.clip as clip
from navir_avsr.runtime.atomic import AtomicFile, atomic_write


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

    from navir_avsr.runtime.atomic import (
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


# -- temporaries carry their host (a cache on NFS is shared by several hosts) --------------
def _dead_pid() -> int:
    """The PID of a child that has exited and been reaped (no process of this host has it, for now)."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_temporary_names_its_host_and_is_judged_by_pid_only_on_that_host(tmp_path, monkeypatch):
    import os
    import time

    from navir_avsr.runtime import atomic
    from navir_avsr.runtime.atomic import STALE_TEMPORARY_AGE_S, is_stale_temporary, temporary_host, temporary_owner

    monkeypatch.setattr(atomic.socket, "gethostname", lambda: "node 7.cluster_a.example.org")
    assert atomic.host_name() == "node-7-cluster-a-example-org"  # only [A-Za-z0-9-]
    tmp = AtomicFile(tmp_path / "a.b.npz").tmp
    assert tmp.name.startswith(f".a.b.npz.{os.getpid()}@node-7-cluster-a-example-org.") and tmp.suffix == ".tmp"
    assert temporary_owner(tmp) == os.getpid() and temporary_host(tmp) == "node-7-cluster-a-example-org"
    monkeypatch.setattr(atomic.socket, "gethostname", lambda: "x" * 300)
    assert len(atomic.host_name()) <= 64 and len(AtomicFile(tmp_path / "a").tmp.name) < 100  # names stay short
    monkeypatch.setattr(atomic.socket, "gethostname", lambda: "this-host")

    dead = _dead_pid()
    here = tmp_path / f".c.npz.{dead}@this-host.7f00ab.tmp"
    there = tmp_path / f".d.npz.{dead}@other-host.7f00ab.tmp"  # host B's writer; its PID means nothing here
    legacy = tmp_path / f".e.npz.{dead}.7f00ab.tmp"  # earlier versions of this host: judged by PID, as before
    legacy_short = tmp_path / f".f.npz.{dead}.tmp"
    for p in (here, there, legacy, legacy_short):
        p.write_bytes(b"")
    assert temporary_host(there) == "other-host" and temporary_owner(there) == dead
    assert temporary_host(legacy) is None and temporary_owner(legacy) == dead
    assert is_stale_temporary(here) and is_stale_temporary(legacy) and is_stale_temporary(legacy_short)
    assert not is_stale_temporary(there)  # a dead-looking PID of another host: kept while young
    assert is_stale_temporary(there, now=time.time() + STALE_TEMPORARY_AGE_S + 1)  # the age rule alone
    live = tmp_path / f".g.npz.{os.getpid()}@other-host.1.tmp"
    live.write_bytes(b"")
    os.utime(live, (time.time() - 2 * STALE_TEMPORARY_AGE_S,) * 2)
    assert is_stale_temporary(live)  # another host's: a PID alive here does not keep it
    assert sorted(p.name for p in atomic.remove_stale_temporaries(tmp_path)) == sorted(
        p.name for p in (here, legacy, legacy_short, live))
    assert there.exists()


# -- JSON lines appended whole ------------------------------------------------------------
def test_jsonl_appender_writes_each_line_with_one_write(tmp_path, monkeypatch):
    import json
    import os

    from navir_avsr.runtime import atomic
    from navir_avsr.runtime.atomic import JsonlAppender

    writes = []
    real_write = os.write

    def counting_write(fd, data):
        writes.append(bytes(data))
        return real_write(fd, data)

    p = tmp_path / "sub" / "a.jsonl"
    p.parent.mkdir()
    p.write_text('{"old": 1}\n')
    monkeypatch.setattr(atomic.os, "write", counting_write)
    with JsonlAppender(p) as out:  # appends by default
        out.append({"i": 1, "path": tmp_path})  # default=str: a Path is written as its text
        out.append({"i": 2, "s": "é" * 5000})  # a long line is one write too
    assert out.closed
    assert writes == [b'{"i": 1, "path": "' + str(tmp_path).encode() + b'"}\n',
                      (json.dumps({"i": 2, "s": "é" * 5000}) + "\n").encode()]
    assert [json.loads(line) for line in p.read_text().splitlines()][0] == {"old": 1}
    with pytest.raises(ValueError, match="closed"):
        out.append({"i": 3})
    with JsonlAppender(p, truncate=True, fsync=True) as out:
        out.append([1, 2])
    assert p.read_bytes() == b"[1, 2]\n"
    with pytest.raises(TypeError):  # nothing written for an object json cannot encode
        with JsonlAppender(p) as out:
            out.append({1j: 1})
    assert p.read_bytes() == b"[1, 2]\n"


def test_jsonl_appender_loops_on_a_short_write_and_ends_a_torn_tail(tmp_path, monkeypatch):
    import os

    from navir_avsr.runtime import atomic
    from navir_avsr.runtime.atomic import JsonlAppender

    real_write = os.write
    chunks = []

    def short_write(fd, data):  # a disk near full: the kernel takes at most 3 bytes per call
        chunks.append(bytes(data[:3]))
        return real_write(fd, data[:3])

    p = tmp_path / "a.jsonl"
    p.write_bytes(b'{"a": 1}\n{"b": ')  # a line torn by a kill of an earlier writer
    monkeypatch.setattr(atomic.os, "write", short_write)
    with JsonlAppender(p) as out:
        out.append({"c": 3})
    # the fragment is ended, so it stays a line of its own (readers skip it) and the new line is whole
    assert p.read_bytes() == b'{"a": 1}\n{"b": \n{"c": 3}\n'
    assert b"".join(chunks) == b'\n{"c": 3}\n'


def test_jsonl_appender_cuts_off_a_line_the_disk_has_no_room_for(tmp_path, monkeypatch):
    import errno
    import os

    from navir_avsr.errors import WriteError
    from navir_avsr.runtime import atomic
    from navir_avsr.runtime.atomic import JsonlAppender

    real_write = os.write
    room = [None]  # bytes the disk still takes; None: no limit

    def full_disk_write(fd, data):
        if room[0] is None:
            return real_write(fd, data)
        if room[0] == 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = real_write(fd, data[:room[0]])
        room[0] -= n
        return n

    p = tmp_path / "a.jsonl"
    p.write_bytes(b'{"a": 1}\n{"b": ')  # a torn tail, ended by the first line that goes in
    monkeypatch.setattr(atomic.os, "write", full_disk_write)
    with JsonlAppender(p) as out:
        room[0] = 5  # the newline ending the fragment and 4 bytes of the line, then the disk is full
        with pytest.raises(WriteError) as info:
            out.append({"c": 3})
        assert p.read_bytes() == b'{"a": 1}\n{"b": '  # cut back to where the line began, fragment included
        assert isinstance(info.value, OSError) and info.value.errno == errno.ENOSPC
        assert str(info.value) == f"cannot write {p}: No space left on device"
        room[0] = None  # space again: the fragment is still ended first
        out.append({"d": 4})
    assert p.read_bytes() == b'{"a": 1}\n{"b": \n{"d": 4}\n'


def test_jsonl_appender_cuts_off_a_line_whose_fsync_fails(tmp_path, monkeypatch):
    import errno

    from navir_avsr.errors import WriteError
    from navir_avsr.runtime import atomic
    from navir_avsr.runtime.atomic import JsonlAppender

    p = tmp_path / "a.jsonl"
    with JsonlAppender(p, fsync=True) as out:
        out.append({"a": 1})

        def failing_fsync(fd):
            raise OSError(errno.EIO, "Input/output error")

        monkeypatch.setattr(atomic.os, "fsync", failing_fsync)
        with pytest.raises(WriteError, match="Input/output error"):
            out.append({"b": 2})
    assert p.read_bytes() == b'{"a": 1}\n'


def test_jsonl_appender_under_a_file_size_limit_leaves_only_whole_lines(tmp_path):
    # A real short write: the kernel stops at RLIMIT_FSIZE, and the next call fails with EFBIG.
    import subprocess
    import sys

    resource = pytest.importorskip("resource")
    p = tmp_path / "a.jsonl"
    code = ("import sys; from navir_avsr.runtime.atomic import JsonlAppender, WriteError\n"
            "with JsonlAppender(sys.argv[1]) as out:\n"
            "    try:\n"
            "        for i in range(100): out.append({'i': i, 'pad': 'x' * 77})\n"
            "    except WriteError as exc: print(exc)\n")

    def limit():
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # so a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))

    done = subprocess.run([sys.executable, "-c", code, str(p)], preexec_fn=limit, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"cannot write {p}: File too large"
    data = p.read_bytes()
    assert 0 < len(data) < 1000 and data.endswith(b"\n")  # 10 lines of 97 bytes; the 11th was cut off
    assert [json.loads(line)["i"] for line in data.splitlines()] == list(range(len(data.splitlines())))


def test_a_failed_atomic_write_is_a_one_line_write_error_naming_the_target(tmp_path, monkeypatch):
    import errno
    import os

    from navir_avsr.errors import NavirError, WriteError
    from navir_avsr.runtime import atomic

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", args[0])

    monkeypatch.setattr(atomic.os, "replace", read_only)
    with pytest.raises(WriteError) as info:
        atomic_write(tmp_path / "a.json", lambda p: p.write_text("{}"))
    assert isinstance(info.value, NavirError) and info.value.errno == errno.EROFS
    assert str(info.value) == f"cannot write {tmp_path / 'a.json'}: Read-only file system"
    assert not list(tmp_path.iterdir())  # the temporary is gone
    monkeypatch.setattr(os, "open", read_only)
    with pytest.raises(WriteError, match="Read-only"):
        atomic.JsonlAppender(tmp_path / "b.jsonl")
