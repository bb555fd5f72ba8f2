"""``mpq_cli.resume``: the code's fingerprint, the sweep's and the job's records, and when a
finished run may stand."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mpq_cli import resume
from mpq_cli.app import CONF_DIR


def _tree(tmp_path: Path) -> tuple[Path, Path]:
    package = Path(resume.__file__).parent
    pkg, conf = tmp_path / "mpq_cli", tmp_path / "conf"
    shutil.copytree(package, pkg, ignore=shutil.ignore_patterns("__pycache__", "conf"))
    shutil.copytree(CONF_DIR, conf, symlinks=False)
    return pkg, conf


def test_any_change_to_a_source_or_a_setting_file_changes_the_digest(tmp_path):
    pkg, conf = _tree(tmp_path)
    before = resume.digest(pkg, conf)
    assert resume.digest(pkg, conf) == before  # the same files, the same digest
    assert before == resume.digest(Path(resume.__file__).parent, CONF_DIR)
    for path in (pkg / "approx" / "table.py", conf / "tuning" / "seller_moving.yaml",
                 conf / "experiment" / "table4_2.yaml"):
        text = path.read_text()
        path.write_text(text + "\n# one line more\n")
        assert resume.digest(pkg, conf) != before, path
        path.write_text(text)
        assert resume.digest(pkg, conf) == before
    (pkg / "approx" / "new.py").write_text("x = 1\n")  # a new module counts too
    assert resume.digest(pkg, conf) != before
    (pkg / "approx" / "new.py").unlink()
    (pkg / "approx" / "__pycache__").mkdir(exist_ok=True)  # bytecode does not
    (pkg / "approx" / "__pycache__" / "table.cpython-311.pyc").write_bytes(b"\0")
    assert resume.digest(pkg, conf) == before


def test_the_fingerprint_names_the_version():
    from mpq_cli import __version__

    version, _, digits = resume.fingerprint(CONF_DIR).rpartition("+")
    assert version == __version__ and len(digits) == 16


def _run(tmp_path: Path, status: str = "complete", fp: str = "v+1",
         config: str = "seed: 0\n") -> Path:
    out = tmp_path / "0_seed=0"
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps({"status": status, "seed": 0}))
    (out / "config.yaml").write_text(config)
    (out / "run.mcap").write_bytes(b"mcap")
    (out / "run.log").write_text("log\n")
    record = resume.SweepRecord(fp, True, ("experiment=x",), "2026-12-25T10:00:00")
    resume.write_job_record(out, record)
    return out


def test_a_run_stands_only_if_complete_made_by_this_code_and_with_the_same_config(tmp_path):
    out = _run(tmp_path)
    assert resume.finished(out, "seed: 0\n", "v+1") == {"status": "complete", "seed": 0}
    assert resume.finished(out, "seed: 1\n", "v+1") is None  # another config: stale
    assert resume.finished(out, "seed: 0\n", "v+2") is None  # other code: stale
    for status in ("failed: boom", "interrupted", "running"):
        assert resume.finished(_run(tmp_path, status), "seed: 0\n", "v+1") is None, status
    out = _run(tmp_path)
    (out / resume.JOB_RECORD).unlink()  # killed after its summary, before its record
    assert resume.finished(out, "seed: 0\n", "v+1") is None
    (out / "summary.json").write_text("{not json")
    resume.write_job_record(out, resume.SweepRecord("v+1", True, (), "t"))
    assert resume.finished(out, "seed: 0\n", "v+1") is None


def test_clearing_a_run_leaves_hydras_folder_and_refuses_a_running_one(tmp_path):
    from mpq_cli.runlock import RunLock

    out = _run(tmp_path)
    (out / ".hydra").mkdir()
    (out / ".hydra" / "config.yaml").write_text("x: 1\n")
    lock = RunLock(out)
    with pytest.raises(resume.StillRunning, match="still running there"):
        resume.clear_run(out)
    assert (out / "summary.json").exists()  # nothing removed
    lock.release()
    resume.clear_run(out)
    assert sorted(p.name for p in out.iterdir()) == [".hydra"]


def test_the_sweep_record_round_trips_and_an_unreadable_one_is_none(tmp_path):
    record = resume.SweepRecord("v+1", False, ("experiment=x", "seed=0,1"), "t0")
    resume.write_sweep_record(tmp_path, record)
    assert resume.read_sweep_record(tmp_path) == record
    (tmp_path / resume.SWEEP_RECORD).write_text("[]")
    assert resume.read_sweep_record(tmp_path) is None
    assert resume.read_sweep_record(tmp_path / "nowhere") is None


def test_only_the_sweep_reproduce_names_may_be_resumed(tmp_path, monkeypatch):
    monkeypatch.delenv(resume.RESUME_ENV, raising=False)
    assert not resume.may_resume(tmp_path)
    monkeypatch.setenv(resume.RESUME_ENV, str(tmp_path / "other"))
    assert not resume.may_resume(tmp_path)
    monkeypatch.setenv(resume.RESUME_ENV, str(tmp_path / "." / "sub" / ".."))
    assert resume.may_resume(tmp_path)
