"""numba's cache compiled again when any source of a family of kernel modules changes."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

from mpq_cli._kernel_cache import cache_dirs, refresh


def _cached(path, stem):
    folder = path.parent / "__pycache__"
    folder.mkdir(exist_ok=True)
    files = [folder / f"{stem}.f-3.py311.nbi", folder / f"{stem}.f-3.py311.1.nbc"]
    for f in files:
        f.write_bytes(b"cached")
    return files


def test_a_changed_source_forgets_the_whole_familys_kernels(tmp_path):
    a, b, other = tmp_path / "a.py", tmp_path / "b.py", tmp_path / "other.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    other.write_text("z = 3\n")
    stamp = tmp_path / "__pycache__" / "sources.sha256"
    assert refresh([a, b], stamp)  # no stamp yet: whatever is cached may be stale
    cached = _cached(a, "a") + _cached(b, "b")
    kept = _cached(other, "other")
    assert not refresh([a, b], stamp)  # the same sources: nothing forgotten
    assert all(f.exists() for f in cached)
    b.write_text("y = 3\n")
    assert refresh([a, b], stamp)
    assert not any(f.exists() for f in cached)  # a's kernels may read b's
    assert all(f.exists() for f in kept)  # not of the family


def test_the_cache_folders_include_the_one_beside_the_source(tmp_path):
    source = tmp_path / "k.py"
    source.write_text("")
    assert next(iter(cache_dirs(source))) == tmp_path / "__pycache__"


def test_a_kernel_sees_the_new_constant_of_another_module(tmp_path):
    # numba keys a cached kernel to its own file: without the family's refresh, kern.py's
    # cached f() would keep returning the X it was compiled with
    (tmp_path / "consts.py").write_text("X = 1\n")
    (tmp_path / "kern.py").write_text(textwrap.dedent("""
        from pathlib import Path
        from mpq_cli._kernel_cache import refresh
        HERE = Path(__file__).resolve().parent
        refresh([HERE / "consts.py", HERE / "kern.py"], HERE / "__pycache__" / "stamp")
        from numba import njit
        from consts import X

        @njit(cache=True)
        def f():
            return X
        """))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}

    def value() -> str:
        return subprocess.run([sys.executable, "-c", "import kern; print(kern.f())"],
                              cwd=tmp_path, env=env, capture_output=True, text=True,
                              check=True).stdout.strip()

    assert value() == "1"
    assert list((tmp_path / "__pycache__").glob("kern.f-*.nbi"))  # cached
    (tmp_path / "consts.py").write_text("X = 2\n")
    assert value() == "2"


def test_the_tree_package_stamps_its_family_when_imported():
    from mpq_cli.approx._tree import _fresh

    assert _fresh.STAMP.is_file()
    assert not refresh(_fresh.FAMILY, _fresh.STAMP)  # checked already: nothing to forget
    compiled_callers = {p.name for p in _fresh._PACKAGE.rglob("*.py")
                        if "njit" in p.read_text() and "approx.search" in p.read_text()}
    assert compiled_callers <= {p.name for p in _fresh.FAMILY}
    # the settings' declarations give the layout its slots: a change there is the family's
    assert _fresh._PACKAGE / "approx" / "tree_config.py" in _fresh.FAMILY
