"""Atomic writes and output folders (wmrjax.io.atomic)."""

import os

import pytest

from wmrjax.io import atomic_write_text, check_out_dir, prepare_out_dir


def test_written_files_get_the_permissions_of_a_plain_open(tmp_path):
    old = os.umask(0o027)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
        plain = tmp_path / "b.txt"
        plain.write_text("x")
    finally:
        os.umask(old)
    assert (path.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777) == 0o640


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = atomic_write_text(tmp_path / "r.json", "old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_out_dir_checks(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        check_out_dir(tmp_path / "file")
    full = tmp_path / "full"
    full.mkdir()
    (full / "gains.json").write_text("{}")
    with pytest.raises(ValueError, match="--overwrite"):
        check_out_dir(full)
    assert check_out_dir(full, overwrite=True) == full
    with pytest.raises(ValueError, match="nothing to resume"):
        check_out_dir(full, resume=True, marker="checkpoint.npz")
    new = tmp_path / "new" / "deeper"
    assert not check_out_dir(new).exists()  # a check creates nothing
    assert prepare_out_dir(new, overwrite=False).is_dir()
