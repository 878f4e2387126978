"""`sgnav sim snapshot` and `sgnav sim contact-sheet`: the frame.png + truth.json contract."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.errors import ConfigError
from sgnav.cli import main
from sim_service.camera import CameraConfig
from sim_service.contact_sheet import ContactSheetConfig
from sim_service.contact_sheet import run as contact_sheet
from sim_service.snapshot import SnapshotConfig, run, snapshot
from sim_service.world import DISTRACTOR_SETS, build_scene
from sim_service.world_data import DATA_DIR

SMALL = CameraConfig(width=320, height=240)
OBJECT_KEYS = {"id", "category", "colour", "size_m", "box", "visible_fraction", "distance_m", "position_m"}


def _check_contract(out: Path, width: int, height: int, task: int, layout: str, distractors: str) -> dict:
    frame = cv2.imread(str(out / "frame.png"))
    assert frame is not None and frame.shape == (height, width, 3)
    truth = json.loads((out / "truth.json").read_text())
    assert set(truth) == {"image", "target_id", "ego", "objects"}
    assert truth["image"] == {"width": width, "height": height}
    assert set(truth["ego"]) == {"east", "north", "heading_rad"}
    scene = build_scene(task, layout, distractors, 0)
    assert truth["target_id"] == scene.target_id
    assert [o["id"] for o in truth["objects"]] == [o.id for o in scene.objects]
    for entry in truth["objects"]:
        assert set(entry) == OBJECT_KEYS
        assert entry["position_m"] == pytest.approx(list(scene.get(entry["id"]).position(0.0)), abs=1e-3)
        assert isinstance(entry["category"], str) and isinstance(entry["colour"], str)
        assert 0.0 <= entry["visible_fraction"] <= 1.0 and entry["distance_m"] >= 0.0
        if entry["box"] is not None:
            x1, y1, x2, y2 = entry["box"]
            assert all(isinstance(v, int) for v in entry["box"])
            assert 0 <= x1 < x2 <= width and 0 <= y1 < y2 <= height
    target = next(o for o in truth["objects"] if o["id"] == truth["target_id"])
    assert target["box"] is not None and target["visible_fraction"] >= 0.5
    return truth


@pytest.mark.parametrize("distractors", DISTRACTOR_SETS)
@pytest.mark.parametrize("layout", ("A", "B", "C", "D"))
@pytest.mark.parametrize("task", (1, 2, 3))
def test_snapshot_contract_for_every_task_layout_and_distractor_set(
    tmp_path: Path, task: int, layout: str, distractors: str
) -> None:
    run(SnapshotConfig(task=task, layout=layout, distractors=distractors, out=tmp_path, camera=SMALL))
    truth = _check_contract(tmp_path, 320, 240, task, layout, distractors)
    categories = {o["category"] for o in truth["objects"] if o["box"] is not None}
    assert {"buoy", "floating_marker", "patrol_boat"} <= categories  # all three targets in view
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.png", "truth.json"]  # no temp files


def test_cli_writes_a_full_size_snapshot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "snap"
    main(
        [
            "sim",
            "snapshot",
            "--task",
            "3",
            "--layout",
            "C",
            "--distractors",
            "all",
            "--seed",
            "0",
            "--out",
            str(out),
        ]
    )
    _check_contract(out, 640, 480, 3, "C", "all")
    assert "yellow_patrol_boat" in capsys.readouterr().out


def test_range_places_the_asv_that_far_from_the_target_facing_it() -> None:
    for task, range_m in ((1, 12.0), (2, 20.0), (3, 30.0)):
        config = SnapshotConfig(task=task, range_m=range_m, seed=3, out=Path("."), camera=SMALL)
        frame, truth, pose = snapshot(config)
        target = truth.target()
        assert target.distance_m == pytest.approx(range_m, abs=0.05)
        assert target.box is not None
        centre_x = 0.5 * (target.box[0] + target.box[2])
        assert abs(centre_x - 160) < 0.15 * 320  # facing it, within the heading jitter
        again = snapshot(config)
        assert again[2] == pose and np.array_equal(again[0], frame)
        other = snapshot(config.model_copy(update={"seed": 4}))
        assert other[2] != pose  # seeded jitter
        assert math.hypot(other[2][0] - pose[0], other[2][1] - pose[1]) < 2 * range_m


@pytest.mark.parametrize("range_m", [900.0, 0.0, -5.0, float("nan")])
def test_impossible_range_names_the_option_and_writes_nothing(tmp_path: Path, range_m: float) -> None:
    out = tmp_path / "never"
    with pytest.raises(ConfigError, match="--range") as info:
        run(SnapshotConfig(task=2, range_m=range_m, out=out, camera=SMALL))
    assert "\n" not in str(info.value)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--task", "4"], "task"),
        (["--task", "1", "--layout", "Z"], "layout 'Z'"),
        (["--task", "1", "--distractors", "fog"], "distractors 'fog'"),
        (["--task", "1", "--range", "5000"], "--range"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["sim", "snapshot", *args, "--out", str(out)])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_bad_scene_file_in_world_dir_fails_cleanly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    world = tmp_path / "world"
    shutil.copytree(DATA_DIR, world)
    path = world / "distractors.yaml"
    path.write_text(path.read_text().replace("lateral_m: 5.0", "lateral_m: four"))
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["sim", "snapshot", "--task", "1", "--world-dir", str(world), "--out", str(out)])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "distractors.yaml" in err and "lateral_m" in err
    assert not out.exists()


def test_edited_world_dir_changes_the_frame(tmp_path: Path) -> None:
    world = tmp_path / "world"
    shutil.copytree(DATA_DIR, world)
    path = world / "appearance.yaml"
    path.write_text(path.read_text().replace("magenta: [226, 38, 196]", "magenta: [120, 0, 255]"))
    base, _, _ = snapshot(SnapshotConfig(task=1, out=tmp_path, camera=SMALL))
    edited, truth, _ = snapshot(SnapshotConfig(task=1, out=tmp_path, camera=SMALL, world_dir=world))
    x1, y1, x2, y2 = truth.target().box
    assert not np.array_equal(base[y1:y2, x1:x2], edited[y1:y2, x1:x2])


def test_out_that_is_a_file_is_refused_and_left_alone(tmp_path: Path) -> None:
    out = tmp_path / "file.txt"
    out.write_text("keep me")
    with pytest.raises(ConfigError, match="--out"):
        run(SnapshotConfig(task=1, out=out, camera=SMALL))
    assert out.read_text() == "keep me"


def test_a_failed_write_leaves_the_old_files(tmp_path: Path) -> None:
    (tmp_path / "frame.png").write_bytes(b"old frame")
    (tmp_path / "truth.json").mkdir()  # cannot be replaced by a file
    with pytest.raises(ConfigError, match="truth.json"):
        run(SnapshotConfig(task=1, out=tmp_path, camera=SMALL))
    assert (tmp_path / "frame.png").read_bytes() == b"old frame"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.png", "truth.json"]


def test_contact_sheet_is_a_labelled_grid_under_the_size_limit(tmp_path: Path) -> None:
    out = tmp_path / "sheet.png"
    contact_sheet(ContactSheetConfig(out=out, tile_width=160))
    sheet = cv2.imread(str(out))
    assert sheet.shape[1] == 3 * 160 and sheet.shape[0] == 8 * (18 + 120)
    assert out.stat().st_size < 1_500_000
    assert sheet[:18, :160].mean() < 60  # dark label strip with light text
    assert sheet[:18, :160].max() > 150
