"""The whole grounding pipeline and the ``sgnav ground`` CLI on the ``hf`` backend (tiny models).

The tiny models have random weights, so these tests check the contract and the wiring (prompt
sets reach the detector, every candidate carries a P+ phrase, the ablation switches act), not
grounding accuracy.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("transformers")
import torch  # noqa: E402
import yaml  # noqa: E402

from grounding_service import Grounder, GroundingConfig  # noqa: E402
from grounding_service.backends.hf_config import HFBackendConfig  # noqa: E402
from services.target_state import TargetState  # noqa: E402
from sgnav.cli import main  # noqa: E402
from tests.hf_tiny import tiny_hf_settings  # noqa: E402

DESCRIPTION = "the yellow patrol boat"


@pytest.fixture(scope="module")
def hf_settings(tmp_path_factory: pytest.TempPathFactory) -> dict:
    torch.set_num_threads(1)
    return tiny_hf_settings(tmp_path_factory.mktemp("hf-pipeline"))


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    image = np.zeros((120, 160, 3), dtype=np.uint8)
    image[:40] = (150, 190, 230)
    image[40:] = (30, 70, 110)
    image[70:90, 60:110] = (230, 200, 30)
    return image


def _config(hf_settings: dict, **overrides) -> GroundingConfig:
    return GroundingConfig.model_validate({"backend": "hf", "hf": hf_settings, **overrides})


def test_grounder_runs_every_stage_on_the_hf_backend(hf_settings: dict, frame: np.ndarray) -> None:
    grounder = Grounder(_config(hf_settings))
    assert grounder.backend_name == "hf"
    grounder.warmup()
    result = grounder.ground(frame, DESCRIPTION)
    assert result.backend == "hf"
    assert result.prompts.positive and result.prompts.negative
    assert len(result.z_t) == 8
    assert set(result.timings_ms) >= {"prompts", "detect", "filter", "verify", "state", "total"}
    assert result.candidates, "the random detector at a low threshold proposes boxes"
    for candidate in result.candidates:
        assert candidate.phrase in result.prompts.positive
        x1, y1, x2, y2 = candidate.box
        assert 0 <= x1 < x2 <= 160 and 0 <= y1 < y2 <= 120
        if candidate.similarity is not None:
            assert -1.0 <= candidate.similarity <= 1.0


def test_verification_and_filtering_switches_reach_the_hf_backend(
    hf_settings: dict, frame: np.ndarray
) -> None:
    # Every similarity exceeds -1 and nothing is filtered: a target must be chosen among the candidates.
    accept_all = _config(hf_settings, filtering=False, thresholds={"tau_s": -1.0})
    result = Grounder(accept_all).ground(frame, DESCRIPTION)
    assert result.target is not None
    assert list(result.target.box) in [list(c.box) for c in result.candidates]
    assert TargetState.from_vector(result.z_t).is_fresh
    # Nothing verifies above +1: no target, and z_t is the null state.
    reject_all = _config(hf_settings, filtering=False, thresholds={"tau_s": 1.0})
    rejected = Grounder(reject_all).ground(frame, DESCRIPTION)
    assert rejected.target is None and TargetState.from_vector(rejected.z_t) == TargetState.null()


def test_sgnav_ground_cli_with_the_hf_backend(
    hf_settings: dict, frame: np.ndarray, tmp_path: Path, capsys
) -> None:
    import imageio.v3 as iio

    image_path = tmp_path / "frame.png"
    iio.imwrite(image_path, frame)
    config_path = tmp_path / "grounding.yaml"
    config_path.write_text(yaml.safe_dump({"hf": hf_settings}), encoding="utf-8")
    main([
        "ground", "--image", str(image_path), "--description", DESCRIPTION, "--description", "the red buoy",
        "--backend", "hf", "--config", str(config_path), "--json",
    ])  # fmt: skip
    results = json.loads(capsys.readouterr().out)
    assert isinstance(results, list) and len(results) == 2
    for result, description in zip(results, (DESCRIPTION, "the red buoy"), strict=True):
        assert set(result) >= {"target", "z_t", "candidates", "prompts", "timings_ms"}
        assert result["description"] == description and result["backend"] == "hf"
        assert result["prompts"]["positive"]
        assert len(result["z_t"]) == 8
        for candidate in result["candidates"]:
            assert set(candidate) >= {"box", "phrase", "det_score", "similarity", "rejected_by"}
            assert candidate["phrase"] in result["prompts"]["positive"]


def test_missing_weights_through_the_cli_is_one_line_exit_2(
    tmp_path: Path, frame: np.ndarray, capsys
) -> None:
    import imageio.v3 as iio

    image_path = tmp_path / "frame.png"
    iio.imwrite(image_path, frame)
    config_path = tmp_path / "grounding.yaml"
    hf = HFBackendConfig(cache_dir=str(tmp_path / "empty-cache"), device="cpu")
    config_path.write_text(yaml.safe_dump({"hf": hf.model_dump()}), encoding="utf-8")
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "ground",
                "--image",
                str(image_path),
                "-d",
                DESCRIPTION,
                "--backend",
                "hf",
                "--config",
                str(config_path),
            ]
        )
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: hf.detector = 'IDEA-Research/grounding-dino-tiny'")
    assert "sgnav models download" in err and "\n" not in err
