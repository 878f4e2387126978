"""services.files: a write that fails leaves the old file (or none), never half a file or a temporary."""

from __future__ import annotations

import stat

import pytest

from services.files import OUTPUT_FILE_MODE, atomic_path, atomic_write_all, atomic_write_text


def test_write_replaces_whole_file_and_is_world_readable(tmp_path):
    target = tmp_path / "deep" / "out.json"
    atomic_write_text(target, "old")
    atomic_write_text(target, "new", fsync=True)
    assert target.read_text() == "new"
    assert stat.S_IMODE(target.stat().st_mode) == OUTPUT_FILE_MODE
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.json"]


def test_failed_writer_keeps_old_content_and_removes_its_temporary(tmp_path):
    target = tmp_path / "plot.png"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError, match="renderer crashed"), atomic_path(target) as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path  # writers choosing a format by suffix work
        tmp.write_text("half")
        raise RuntimeError("renderer crashed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]


def test_write_all_moves_nothing_when_one_file_fails(tmp_path):
    frame, truth = tmp_path / "frame.png", tmp_path / "truth.json"
    atomic_write_all({frame: b"frame-1", truth: b"truth-1"})
    with pytest.raises(TypeError):
        atomic_write_all({frame: b"frame-2", truth: None})  # type: ignore[dict-item]
    assert (frame.read_bytes(), truth.read_bytes()) == (b"frame-1", b"truth-1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.png", "truth.json"]
