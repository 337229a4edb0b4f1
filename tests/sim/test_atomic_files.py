"""Atomic writes give results the mode a new file gets, not mkstemp's private 0600."""

from __future__ import annotations

import os
import stat

from sim.files import atomic_write_text


def test_new_file_gets_the_umask_mode_and_a_replaced_file_keeps_its_mode(tmp_path):
    old = os.umask(0o022)
    try:
        p = tmp_path / "result.json"
        atomic_write_text(p, "{}")
        assert stat.S_IMODE(p.stat().st_mode) == 0o644
        os.chmod(p, 0o600)
        atomic_write_text(p, "[]")
        assert stat.S_IMODE(p.stat().st_mode) == 0o600 and p.read_text() == "[]"
        os.umask(0o077)
        q = tmp_path / "private.json"
        atomic_write_text(q, "{}")
        assert stat.S_IMODE(q.stat().st_mode) == 0o600
    finally:
        os.umask(old)
