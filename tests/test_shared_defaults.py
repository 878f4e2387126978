"""One home for each shared default; CLI options take theirs from the config models; checks on the models."""

from __future__ import annotations

import inspect

import pytest
from pydantic import ValidationError

from services.target_state import DEFAULT_CACHE_MAX_AGE_STEPS, DEFAULT_REFRESH_INTERVAL_STEPS


def test_refresh_interval_and_cache_age_have_one_home() -> None:
    from control_client.config import ControlConfig
    from grounding_service.config import GroundingConfig
    from sgnav.loop import LoopConfig
    from sim_service.env import EnvConfig

    assert (DEFAULT_REFRESH_INTERVAL_STEPS, DEFAULT_CACHE_MAX_AGE_STEPS) == (5, 10)
    control = ControlConfig(description="the red buoy")
    grounding = GroundingConfig()
    assert EnvConfig().refresh_interval == DEFAULT_REFRESH_INTERVAL_STEPS
    assert control.refresh_every == DEFAULT_REFRESH_INTERVAL_STEPS
    assert grounding.steps_per_refresh == DEFAULT_REFRESH_INTERVAL_STEPS
    assert LoopConfig().refresh_every == DEFAULT_REFRESH_INTERVAL_STEPS
    assert control.max_age_steps == grounding.max_age_steps == DEFAULT_CACHE_MAX_AGE_STEPS


def _option_defaults(command) -> dict[str, object]:
    return {
        name: p.default
        for name, p in inspect.signature(command).parameters.items()
        if p.default is not inspect.Parameter.empty
    }


def test_control_run_options_default_to_control_config() -> None:
    from control_client.cli import control_run
    from control_client.config import ControlConfig
    from services.bus import BusConfig

    options = _option_defaults(control_run)
    shared = set(options) & set(ControlConfig.model_fields)
    assert {"vehicle", "grounding", "rate_hz", "refresh_every", "safe_stop_after_s"} <= shared
    assert {"method", "seed", "lockstep", "grounding_timeout_s", "max_steps", "checkpoint_dir"} <= shared
    for name in shared:
        assert options[name] == ControlConfig.model_fields[name].default, name
    # The bus flags override a --bus-config file only when given: unset, the mode is BusConfig's own.
    assert options["mode"] is None and options["bus_config"] is None
    from services.bus import bus_config_from

    assert bus_config_from(None, "test", mode=options["mode"]).mode == BusConfig.model_fields["mode"].default


def test_train_options_default_to_train_config() -> None:
    from training.cli import train
    from training.ppo.config import TrainConfig

    options = _option_defaults(train)
    for name in ("method", "seed", "preset"):
        assert options[name] == TrainConfig.model_fields[name].default, name


def test_training_config_module_stays_light() -> None:
    import subprocess
    import sys

    code = (
        "import sys, training.cli\n"
        "heavy = [m for m in ('torch', 'stable_baselines3', 'cv2') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("url", ["inproc", "http://127.0.0.1:8000", "https://grounding.example:443"])
def test_control_config_accepts_inproc_and_urls(url: str) -> None:
    from control_client.config import ControlConfig

    assert ControlConfig(description="the red buoy", grounding=url).grounding == url


def test_control_config_checks_grounding_and_method() -> None:
    from control_client.config import ControlConfig
    from services.config import validate
    from services.errors import ConfigError

    with pytest.raises(ValidationError, match="use 'inproc' or a URL"):
        ControlConfig(description="the red buoy", grounding="127.0.0.1:8000")
    with pytest.raises(ConfigError, match="field 'grounding' = 'ftp://x'.*use 'inproc' or a URL"):
        validate(ControlConfig, {"description": "x", "grounding": "ftp://x"}, "control run")
    with pytest.raises(ConfigError, match="'oracle' needs simulator ground truth"):
        validate(ControlConfig, {"description": "x", "method": "oracle"}, "control run")


def test_control_run_reports_a_bad_grounding_option_without_a_traceback() -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "sgnav.cli", "control", "run", "--description", "x", "--grounding", "ftp://x"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode != 0
    assert "use 'inproc' or a URL" in done.stderr and "Traceback" not in done.stderr
