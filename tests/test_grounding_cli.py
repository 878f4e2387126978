"""``sgnav ground``: file decoding, JSON contract, one object vs list, bad files, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from grounding_service import cli
from grounding_service.config import GroundingConfig
from services.contract import GroundingResult
from services.errors import ConfigError, InputError
from sgnav.cli import main
from tests.grounding_synth import Obj, SynthBackend, draw_scene

IMG, BOXES = draw_scene(
    [Obj("floating_marker", "magenta", 60, 150, 20), Obj("patrol_boat", "yellow", 200, 220, 30)]
)


@pytest.fixture()
def png(tmp_path: Path) -> Path:
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), IMG[:, :, ::-1])
    return path


def test_decode_png_and_jpeg(tmp_path: Path, png: Path) -> None:
    assert np.array_equal(cli.decode_image(png), IMG)
    jpg = tmp_path / "frame.jpg"
    cv2.imwrite(str(jpg), IMG[:, :, ::-1])
    decoded = cli.decode_image(jpg)
    assert decoded.shape == IMG.shape and np.abs(decoded.astype(int) - IMG).mean() < 6


def test_decode_keeps_grayscale_alpha_and_16_bit(tmp_path: Path) -> None:
    gray = tmp_path / "g.png"
    cv2.imwrite(str(gray), IMG[:, :, 0])
    assert cli.decode_image(gray).ndim == 2
    deep = tmp_path / "d.png"
    cv2.imwrite(str(deep), (IMG.astype(np.uint16) * 257)[:, :, ::-1])
    assert cli.decode_image(deep).dtype == np.uint16
    rgba = tmp_path / "a.png"
    cv2.imwrite(str(rgba), np.dstack([IMG[:, :, ::-1], np.full(IMG.shape[:2], 200, np.uint8)]))
    assert np.array_equal(cli.decode_image(rgba)[:, :, :3], IMG)


@pytest.mark.parametrize("cut", [0.5, 0.95])
def test_truncated_files_are_refused(tmp_path: Path, png: Path, cut: float) -> None:
    data = png.read_bytes()
    bad = tmp_path / "cut.png"
    bad.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(InputError, match="truncated"):
        cli.decode_image(bad)
    ok, jpeg = cv2.imencode(".jpg", IMG)
    cut_jpg = tmp_path / "cut.jpg"
    cut_jpg.write_bytes(jpeg.tobytes()[: int(len(jpeg) * cut)])
    with pytest.raises(InputError, match="truncated"):
        cli.decode_image(cut_jpg)


def test_not_an_image_missing_file_and_huge_header(tmp_path: Path, png: Path) -> None:
    text = tmp_path / "x.png"
    text.write_text("hello")
    with pytest.raises(InputError, match="not a PNG or JPEG"):
        cli.decode_image(text)
    with pytest.raises(InputError, match="no such file"):
        cli.decode_image(tmp_path / "missing.png")
    data = bytearray(png.read_bytes())
    data[16:24] = (10_000).to_bytes(4, "big") + (10_000).to_bytes(4, "big")  # claims 100 MP
    huge = tmp_path / "huge.png"
    huge.write_bytes(bytes(data))
    with pytest.raises(InputError, match="MP"):
        cli.decode_image(huge)


def test_run_and_json_contract(png: Path) -> None:
    results = cli.run(png, ["the magenta ball", "the yellow patrol boat"], GroundingConfig(), SynthBackend())
    listed = json.loads(cli.render_json(results))
    assert isinstance(listed, list) and len(listed) == 2
    assert [r["description"] for r in listed] == ["the magenta ball", "the yellow patrol boat"]
    for item in listed:
        GroundingResult.model_validate(item)
        assert set(item) >= {"target", "z_t", "candidates", "prompts", "timings_ms"}
        assert set(item["timings_ms"]) == {"prompts", "detect", "filter", "verify", "state", "total"}
        assert {"box", "phrase", "det_score", "similarity", "rejected_by"} <= set(item["candidates"][0])
    single = json.loads(cli.render_json(results[:1]))
    assert isinstance(single, dict) and single["target"]["box"][0] == pytest.approx(BOXES[0][0], abs=2)


def test_run_needs_a_description(png: Path) -> None:
    with pytest.raises(InputError):
        cli.run(png, [], GroundingConfig(), SynthBackend())


def test_summary_prints(png: Path) -> None:
    lines: list[str] = []
    cli.print_summary(
        cli.run(png, ["the red tanker"], GroundingConfig(), SynthBackend()),
        echo=lambda x: lines.append(str(x)),
    )
    assert "no target" in lines[0]


def test_build_config_file_and_override(tmp_path: Path) -> None:
    conf = tmp_path / "g.yaml"
    conf.write_text("backend: lite\nfiltering: false\nthresholds:\n  tau_s: 0.3\n")
    cfg = cli.build_config(conf, "hf")
    assert cfg.backend == "hf" and cfg.filtering is False and cfg.thresholds.tau_s == 0.3
    conf.write_text("thresholds:\n  tau_s: 7\n")
    with pytest.raises(ConfigError, match="tau_s"):
        cli.build_config(conf)


def test_cli_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"\xff\xd8\xff\xe0garbage")
    with pytest.raises(SystemExit) as exit_info:
        main(["ground", "--image", str(bad), "--description", "the red buoy", "--json"])
    assert exit_info.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_cli_without_image_shows_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["ground"])
    assert exit_info.value.code == 2 and "--description" in capsys.readouterr().out


def test_reported_timings_are_a_warm_pass_of_each_description(png: Path) -> None:
    backend = SynthBackend()
    descriptions = ["the magenta ball", "the yellow patrol boat"]
    results = cli.run(png, descriptions, GroundingConfig(), backend)
    warmup = SynthBackend()
    warmup.warmup()
    # the backend's own warm-up, then a warm-up pass and the reported pass for each description
    assert backend.calls["detect"] == warmup.calls["detect"] + 2 * len(descriptions)
    # the warm pass answers as a fresh grounder's first would
    from grounding_service.pipeline import Grounder

    fresh = Grounder(GroundingConfig(), SynthBackend()).ground(cli.decode_image(png), descriptions[0])
    assert results[0].target.box == fresh.target.box and results[0].z_t == fresh.z_t
