"""The report's cache of values computed from the code alone (mpq_cli/report/cache.py)."""

from __future__ import annotations

import os

import pytest

from mpq_cli.report import cache


@pytest.fixture
def folder(monkeypatch, tmp_path):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "c"))
    return tmp_path / "c"


def test_a_value_kept_is_read_back_for_the_same_name_and_inputs_only(folder):
    assert cache.load("curve", [0.7, [1.0]]) is None
    cache.store("curve", [0.7, [1.0]], [[1.0, 3, 0.25]])
    assert cache.load("curve", [0.7, [1.0]]) == [[1.0, 3, 0.25]]
    assert cache.load("curve", [0.7, [2.0]]) is None
    assert cache.load("other", [0.7, [1.0]]) is None
    assert [p.name.startswith("curve-") for p in folder.iterdir()] == [True]  # no temp left


def test_other_code_finds_nothing_kept(folder, monkeypatch):
    from mpq_cli import resume

    cache.store("curve", [1], [2])
    fingerprint = resume.fingerprint
    monkeypatch.setattr(resume, "fingerprint", lambda conf: fingerprint(conf) + ".changed")
    assert cache.load("curve", [1]) is None


def test_a_file_cut_short_reads_as_nothing_kept(folder):
    cache.store("curve", [1], {"a": [1, 2, 3]})
    (path,) = folder.iterdir()
    path.write_text(path.read_text()[:5])
    assert cache.load("curve", [1]) is None


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root may write into a read-only folder")
def test_a_folder_that_cannot_be_written_keeps_nothing_and_says_nothing(folder, capfd):
    folder.mkdir()
    folder.chmod(0o500)
    try:
        cache.store("curve", [1], [2])
        assert cache.load("curve", [1]) is None
    finally:
        folder.chmod(0o700)
    assert capfd.readouterr() == ("", "")


def test_a_file_where_the_folder_should_be_keeps_nothing(folder):
    folder.write_text("not a folder")
    cache.store("curve", [1], [2])  # no exception: the value is computed each time instead
    assert cache.load("curve", [1]) is None


def test_the_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "given"))
    assert cache.cache_dir() == tmp_path / "given"
    monkeypatch.delenv(cache.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "mpq"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "mpq"
