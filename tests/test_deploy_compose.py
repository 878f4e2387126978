"""docker-compose.yml and the Dockerfile, checked without a Docker engine."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
import yaml

from sgnav.loop import compose_endpoints, load_loop_config, process_commands
from tests.conftest import REPO_ROOT, SGNAV_EXE

COMPOSE_FILE = REPO_ROOT / "docker-compose.yml"
ROLE_OF_SERVICE = {"sim": "sim", "grounding": "grounding", "controller": "control"}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE_FILE.read_text())


def test_compose_file_validates_against_the_compose_specification(compose: dict, shared_dir) -> None:
    import jsonschema

    schema = json.loads((shared_dir / "schemas" / "compose-spec.json").read_text())
    # The schema is draft-07; naming the validator keeps jsonschema from guessing.
    jsonschema.Draft7Validator(schema).validate(compose)


def test_compose_commands_are_the_loop_that_sgnav_up_runs(compose: dict) -> None:
    config = load_loop_config()
    expected = process_commands(config, compose_endpoints(config))
    for service, role in ROLE_OF_SERVICE.items():
        assert compose["services"][service]["command"] == expected[role], service


def test_every_service_command_is_a_real_sgnav_command(compose: dict) -> None:
    for name, service in compose["services"].items():
        command = service.get("command", [])
        if not command or command[0] != "sgnav":
            continue
        # Sub-command path: the words before the first option ("sim run", "serve", "control run").
        words = []
        for word in command[1:]:
            if word.startswith("-"):
                break
            words.append(word)
        assert words, name
        result = subprocess.run(
            [SGNAV_EXE, *words, "--help"],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "COLUMNS": "250", "NO_COLOR": "1"},
        )
        assert result.returncode == 0, f"{name}: sgnav {' '.join(words)} --help failed: {result.stderr}"
        # Every option the service passes must be one the command documents.
        for word in command[1:]:
            if word.startswith("--"):
                assert word in result.stdout, f"{name}: option {word} not in `sgnav {' '.join(words)} --help`"


def test_deployment_is_explicit_and_minimal(compose: dict) -> None:
    services = compose["services"]
    router = services["zenoh-router"]
    assert router["image"].startswith("eclipse/zenoh:") and not router["image"].endswith(":latest")
    for name, service in services.items():
        assert "restart" in service, name
        for port in service.get("ports", []):
            assert str(port).startswith("127.0.0.1:"), f"{name} publishes {port} beyond loopback"
        for word in service.get("command", []):
            if word.startswith("tcp/"):
                assert "zenoh-router" in word, f"{name} must connect to the router explicitly"
    for name in ("grounding", "zenoh-router", "grounding-gpu"):
        assert "healthcheck" in services[name], name
    gpu = services["grounding-gpu"]
    assert gpu["profiles"] == ["gpu"] and "hf" in gpu["command"] and gpu["volumes"]


def test_zenoh_router_config_is_a_valid_zenoh_config() -> None:
    import zenoh

    config = zenoh.Config.from_file(str(REPO_ROOT / "services" / "zenoh" / "router.json5"))
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


def test_dockerfile_installs_the_project_with_the_pinned_torch() -> None:
    dockerfile = (REPO_ROOT / "services" / "docker" / "Dockerfile").read_text()
    assert "torch==2.13.0" in dockerfile and "pip install ." in dockerfile
    for package in ("services", "sim_service", "grounding_service", "control_client", "sgnav"):
        assert f"COPY {package} ./{package}" in dockerfile
