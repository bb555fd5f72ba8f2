"""numba's cache compiled again when any source of a family of kernel modules changes."""

from __future__ import annotations

import os

from mpq_cli._kernel_cache import refresh


def test_a_changed_source_touches_the_whole_family(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    stamp = tmp_path / "__pycache__" / "sources.sha256"
    assert refresh([a, b], stamp)  # no stamp yet: whatever is cached may be stale
    os.utime(a, (1, 1))
    os.utime(b, (1, 1))
    assert not refresh([a, b], stamp)  # the same sources: nothing touched
    assert a.stat().st_mtime == b.stat().st_mtime == 1
    b.write_text("y = 3\n")
    os.utime(b, (1, 1))  # even with its old time back, as an editor may leave it
    assert refresh([a, b], stamp)
    assert a.stat().st_mtime > 1 and b.stat().st_mtime > 1  # a's kernels call b's


def test_the_tree_package_stamps_its_family_when_imported():
    from mpq_cli.approx._tree import _fresh

    assert _fresh.STAMP.is_file()
    assert not refresh(_fresh.FAMILY, _fresh.STAMP)  # checked already: nothing to touch
    compiled_callers = {p.name for p in _fresh._PACKAGE.rglob("*.py")
                        if "njit" in p.read_text() and "approx.search" in p.read_text()}
    assert compiled_callers <= {p.name for p in _fresh.FAMILY}
