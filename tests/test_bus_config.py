"""``--bus-config``: a command's bus settings from defaults, a file and flags, each over the last."""

from __future__ import annotations

import subprocess

import pytest

from services.bus import bus_config_from
from services.errors import ConfigError
from tests.conftest import SGNAV_EXE


def test_file_over_defaults_and_flags_over_file(tmp_path) -> None:
    path = tmp_path / "bus.yaml"
    path.write_text("mode: client\nconnect: [tcp/10.0.0.1:7447]\nuser: asv0\npassword_file: pw\n")
    bus = bus_config_from(
        path, "test", defaults={"connect": ["tcp/127.0.0.1:7447"], "connect_timeout_ms": -1}
    )
    assert (bus.mode, bus.connect, bus.user, bus.connect_timeout_ms) == (
        "client",
        ["tcp/10.0.0.1:7447"],
        "asv0",
        -1,
    )
    flagged = bus_config_from(path, "test", connect="tcp/127.0.0.1:1, tcp/127.0.0.1:2", mode="peer")
    assert flagged.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert flagged.mode == "peer" and flagged.user == "asv0"


def test_without_file_the_flags_and_defaults() -> None:
    bus = bus_config_from(None, "test", listen="tcp/127.0.0.1:7450")
    assert bus.listen == ["tcp/127.0.0.1:7450"] and bus.connect == [] and bus.mode == "peer"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("connect: [tls/127.0.0.1:7447]\n", "needs tls"),
        ("user: asv0\n", "has no password"),
        ("mode: satellite\n", "mode"),
        ("conect: [tcp/127.0.0.1:7447]\n", "conect"),
    ],
)
def test_bad_file_names_the_problem(tmp_path, text: str, expected: str) -> None:
    path = tmp_path / "bus.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=expected):
        bus_config_from(path, "test")


def test_control_run_refuses_a_bad_bus_file(tmp_path) -> None:
    path = tmp_path / "bus.yaml"
    path.write_text("user: asv0\n")
    result = subprocess.run(
        [SGNAV_EXE, "control", "run", "--description", "the red buoy", "--bus-config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "has no password" in result.stderr and str(path) in result.stderr
