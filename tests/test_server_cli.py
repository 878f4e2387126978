"""``sgnav serve`` / ``sgnav ground stream`` configuration: flags, config files, the token, refusals."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from grounding_service.pipeline import Grounder
from grounding_service.server.runner import config_json, run_server, uvicorn_settings
from grounding_service.server.settings import ServerConfig
from grounding_service.server_cli import TOKEN_ENV, build_server_config, resolve_token
from grounding_service.stream_cli import build_stream_config
from services.errors import ConfigError, ServiceUnavailableError
from tests.grounding_synth import SynthBackend


def test_defaults_bind_loopback_with_the_lite_backend():
    config = build_server_config()
    assert (config.host, config.port, config.workers) == ("127.0.0.1", 8000, 1)
    assert config.grounding.backend == "lite" and config.token is None and not config.zenoh


def test_flags_override_a_server_config_file(tmp_path):
    path = tmp_path / "server.yaml"
    path.write_text("port: 9001\nconcurrency:\n  max_queue: 3\ngrounding:\n  max_age_steps: 4\n")
    config = build_server_config(
        path, port=9100, backend="hf", max_concurrency=2, connect="tcp/127.0.0.1:7999"
    )
    assert config.port == 9100 and config.grounding.backend == "hf" and config.grounding.max_age_steps == 4
    assert config.concurrency.max_concurrency == 2 and config.concurrency.max_queue == 3
    assert config.zenoh and config.stream.bus.connect == [
        "tcp/127.0.0.1:7999"
    ]  # an endpoint turns the stream on


def test_a_grounding_config_file_is_accepted_as_is(tmp_path):
    path = tmp_path / "grounding.yaml"
    path.write_text("backend: lite\nsteps_per_refresh: 3\nthresholds:\n  tau_s: 0.3\n")
    config = build_server_config(path)
    assert config.grounding.steps_per_refresh == 3 and config.grounding.thresholds.tau_s == 0.3


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("port: 8000\nsteps_per_refresh: 3\n", "mixes server keys"),
        ("port: not-a-port\n", "port"),
        ("limits:\n  max_image_pixels: 0\n", "limits.max_image_pixels"),
        ("- a list\n", "dict"),
        ("grounding:\n  backend: yolo\n", "grounding.backend"),
    ],
)
def test_bad_config_files_name_the_field(tmp_path, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        build_server_config(path)


def test_zenoh_stream_needs_a_single_worker():
    with pytest.raises(ConfigError, match="workers=2"):
        build_server_config(workers=2, zenoh=True)
    assert build_server_config(workers=2).workers == 2


def test_token_comes_from_the_file_first_then_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert resolve_token(None) is None
    monkeypatch.setenv(TOKEN_ENV, "from-env")
    assert resolve_token(None) == "from-env"
    path = tmp_path / "token"
    path.write_text("  from-file\n")
    assert resolve_token(path) == "from-file"
    path.write_text("\n")
    with pytest.raises(ConfigError, match="empty"):
        resolve_token(path)
    with pytest.raises(ConfigError, match="no such file"):
        resolve_token(tmp_path / "missing")
    config = build_server_config(token="abc")
    assert config.token is not None and "abc" not in repr(config)  # never printed
    assert ServerConfig.model_validate_json(config_json(config)).token.get_secret_value() == "abc"


def test_stream_defaults_to_the_loopback_router_and_takes_workers():
    config = build_stream_config(workers=3, instance="g7")
    assert config.stream.bus.connect == ["tcp/127.0.0.1:7447"] and config.stream.workers == 3
    assert config.stream.instance == "g7"
    with pytest.raises(ConfigError, match="instance"):
        build_stream_config(instance="bad id")


def test_a_busy_port_is_a_clean_error():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        config = ServerConfig(port=port, log_level="critical")
        with pytest.raises(ServiceUnavailableError, match=f"127.0.0.1:{port}"):
            run_server(config, grounder_factory=lambda cfg: Grounder(cfg, SynthBackend()))


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["serve", "--backend", "yolo"], "yolo"),
        (["serve", "--workers", "2", "--zenoh"], "workers=2"),
        (["serve", "--port", "70000"], "port"),
        (["serve", "--token-file", "/nonexistent/token"], "token"),
        (["ground", "stream", "--instance", "a/b"], "instance"),
    ],
)
def test_cli_refuses_bad_flags_with_one_line(argv, needle, capsys):
    from sgnav.cli import main

    with pytest.raises(SystemExit) as exited:
        main(argv)
    stderr = capsys.readouterr().err
    assert exited.value.code == 2, stderr
    assert needle in stderr and "Traceback" not in stderr


def test_help_does_not_import_heavy_libraries():
    code = (
        "import sys; from sgnav.cli import build_app; build_app(); "
        "heavy = [m for m in ('fastapi', 'uvicorn', 'zenoh', 'torch', 'cv2') if m in sys.modules]; "
        "print(heavy)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "[]", done.stdout + done.stderr


def test_a_bus_endpoint_in_use_stops_the_server_with_the_reason():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        config = build_server_config(port=0, listen=endpoint, log_level="critical")
        with pytest.raises(ServiceUnavailableError, match="failed to load"):
            run_server(config, grounder_factory=lambda cfg: Grounder(cfg, SynthBackend()))


def test_private_docs_flag_and_http_limits_from_a_config_file(tmp_path):
    assert build_server_config().public_docs and not build_server_config(public_docs=False).public_docs
    path = tmp_path / "server.yaml"
    path.write_text("http:\n  header_timeout_s: 3\n  max_connections: 32\n")
    config = build_server_config(path)
    assert config.http.header_timeout_s == 3 and config.http.max_connections == 32
    settings = uvicorn_settings(config)
    assert settings["limit_concurrency"] == 32 and settings["http"].keywords["header_timeout_s"] == 3
