"""`docker compose up` for real: the image is built and the full loop runs in containers.

The test installs what it needs when it can (Debian's docker.io, docker-compose and debootstrap),
starts a Docker daemon if none answers (and stops it at the end), builds a base image from Debian
with debootstrap (Docker Hub is not reachable where CI runs; ``SGNAV_DOCKER_BASE_IMAGE=IMAGE`` names
one to use instead, e.g. python:3.11-slim-bookworm), builds the project image from
services/docker/Dockerfile with this machine's pip sources, and runs docker-compose.yml with
tests/data/compose.test.yml (which only swaps the router image) for the seeded lockstep Task-1
episode of services/deploy/loop.yaml. Without root, apt or a daemon that starts, it skips and says why.

Kept between runs, for time: the debootstrap base image (``sgnav-test-base:*``; a rebuilt one would
have a new id and void the build cache) and the daemon's build cache. Everything else it made is
removed: the project image, the containers, the compose network and the daemon it started.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest
import yaml

from tests.conftest import REPO_ROOT, free_port, wait_until

pytestmark = [pytest.mark.docker, pytest.mark.slow]

COMPOSE_FILE = REPO_ROOT / "docker-compose.yml"
TEST_OVERRIDE = REPO_ROOT / "tests" / "data" / "compose.test.yml"
#: The services of the CPU loop, each in its own container.
SERVICES = ("zenoh-router", "grounding", "sim", "controller")
DEBIAN_PACKAGES = ("docker.io", "docker-compose", "debootstrap")
DEBIAN_MIRROR = os.environ.get("SGNAV_DEBIAN_MIRROR", "http://deb.debian.org/debian")
#: What the Dockerfile needs of a base image besides Debian bookworm: Python 3.11 with venv, CA certificates.
BASE_RECIPE = ("bookworm", "minbase", "python3,python3-venv,ca-certificates")
BASE_IMAGE_ENV = ("PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin", "LANG=C.UTF-8")
DAEMON_START_TIMEOUT_S = 60.0
BUILD_TIMEOUT_S = 1500.0
#: From `up` to the simulator's exit after its one episode (about a minute on this machine's two cores).
EPISODE_TIMEOUT_S = 420.0
STOP_TIMEOUT_S = 20
EPISODE_LINE = re.compile(r"episode (\d+) ended: (\S+) after (\d+) steps")
CONTROL_LINE = re.compile(r"control: (\d+) commands, (\d+) grounded frames")
LOG_TAIL_CHARS = 4000


def _run(argv: list[str], timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(a) for a in argv], capture_output=True, text=True, timeout=timeout, env=env, errors="replace"
    )


def _tail(text: str, chars: int = LOG_TAIL_CHARS) -> str:
    return text if len(text) <= chars else "..." + text[-chars:]


# ---------------------------------------------------------------------- the Docker engine
@dataclass
class Docker:
    cli: str  # docker CLI for images, containers and logs
    build: list[str]  # a CLI (and its environment) that builds with BuildKit (RUN --mount, --secret)
    build_env: dict[str, str]
    compose: list[str]
    daemon: subprocess.Popen | None = None  # the dockerd this test started, if any

    def __call__(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
        return _run([self.cli, *args], timeout=timeout)

    def inspect(self, ref: str) -> dict | None:
        result = self("inspect", ref)
        return json.loads(result.stdout)[0] if result.returncode == 0 else None


def _missing_packages() -> list[str]:
    missing = []
    if not (shutil.which("dockerd") and shutil.which("docker")):
        missing.append("docker.io")
    if not shutil.which("docker-compose"):
        missing.append("docker-compose")
    if not shutil.which("debootstrap") and "SGNAV_DOCKER_BASE_IMAGE" not in os.environ:
        missing.append("debootstrap")
    return missing


def _install_packages(packages: list[str]) -> None:
    if os.geteuid() != 0:
        pytest.skip(f"needs {', '.join(packages)} and is not root to install them (apt-get install -y ...)")
    if not shutil.which("apt-get"):
        pytest.skip(f"needs {', '.join(packages)} and this machine has no apt-get")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = ["apt-get", "install", "-y", *packages]
    result = _run(install, timeout=900, env=env)
    if result.returncode != 0:  # stale package lists: update once and retry
        _run(["apt-get", "update"], timeout=600, env=env)
        result = _run(install, timeout=900, env=env)
    if result.returncode != 0 or _missing_packages():
        pytest.skip(f"cannot install {', '.join(packages)}: {_tail(result.stdout + result.stderr, 1500)}")


def _daemon_answers(cli: str) -> bool:
    try:
        return _run([cli, "info", "--format", "{{.ServerVersion}}"], timeout=20).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def _start_daemon(cli: str, log_path: Path) -> subprocess.Popen:
    if os.geteuid() != 0:
        pytest.skip("no Docker daemon answers and this test is not root to start dockerd")
    with open(log_path, "ab") as log:
        daemon = subprocess.Popen(
            ["dockerd"],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    def answers() -> bool:
        if daemon.poll() is not None:
            pytest.skip(
                f"dockerd exited with {daemon.returncode}: {_tail(log_path.read_text(errors='replace'), 999)}"
            )
        return _daemon_answers(cli)

    try:
        wait_until(answers, DAEMON_START_TIMEOUT_S, "dockerd to answer", poll_s=0.5)
    except AssertionError:
        _stop_daemon(daemon)
        pytest.skip(
            f"dockerd did not answer in {DAEMON_START_TIMEOUT_S:.0f} s: {_tail(log_path.read_text(), 1500)}"
        )
    return daemon


def _stop_daemon(daemon: subprocess.Popen) -> None:
    if daemon.poll() is None:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(timeout=60)
        except subprocess.TimeoutExpired:
            daemon.kill()
            daemon.wait(timeout=30)


def _buildkit_cli() -> tuple[list[str], dict[str, str]]:
    """A docker CLI that builds with BuildKit: one with buildx, or a pre-23 one (Debian's 20.10)."""
    candidates = dict.fromkeys(
        p for p in (shutil.which("docker"), "/usr/bin/docker") if p and os.path.exists(p)
    )
    for cli in candidates:
        if _run([cli, "buildx", "version"], timeout=30).returncode == 0:
            return [cli, "buildx", "build", "--load"], {}
        version = _run([cli, "version", "--format", "{{.Client.Version}}"], timeout=30).stdout.strip()
        if version and version.split(".")[0].isdigit() and int(version.split(".")[0]) < 23:
            return [cli, "build"], {"DOCKER_BUILDKIT": "1"}
    pytest.skip(f"no docker CLI here builds with BuildKit ({', '.join(candidates)}): install docker-buildx")


@pytest.fixture(scope="module")
def docker(tmp_path_factory):
    missing = _missing_packages()
    if missing:
        _install_packages(missing)
    cli = shutil.which("docker")
    daemon = None
    if not _daemon_answers(cli):
        daemon = _start_daemon(cli, tmp_path_factory.mktemp("dockerd") / "dockerd.log")
    try:
        build, build_env = _buildkit_cli()
        yield Docker(cli=cli, build=build, build_env=build_env, compose=["docker-compose"], daemon=daemon)
    finally:
        if daemon is not None:
            _stop_daemon(daemon)


# ----------------------------------------------------------------------------- the images
@pytest.fixture(scope="module")
def base_image(docker: Docker, tmp_path_factory) -> str:
    """A Debian bookworm image with Python 3.11 (``SGNAV_DOCKER_BASE_IMAGE`` names one to use instead).

    Built with debootstrap and ``docker import`` when its tag is absent, and kept: the build cache of the
    project image hangs on its id.
    """
    if "SGNAV_DOCKER_BASE_IMAGE" in os.environ:
        return os.environ["SGNAV_DOCKER_BASE_IMAGE"]
    suite, variant, include = BASE_RECIPE
    recipe = hashlib.sha256(repr((BASE_RECIPE, BASE_IMAGE_ENV, DEBIAN_MIRROR)).encode()).hexdigest()
    tag = f"sgnav-test-base:{suite}-{recipe[:12]}"
    if docker.inspect(tag) is not None:
        return tag
    if os.geteuid() != 0:
        pytest.skip(f"{tag} is absent and debootstrap needs root; SGNAV_DOCKER_BASE_IMAGE names another base")
    rootfs = tmp_path_factory.mktemp("base") / "rootfs"
    try:
        result = _run(
            ["debootstrap", f"--variant={variant}", f"--include={include}", suite, rootfs, DEBIAN_MIRROR],
            timeout=900,
        )
        if result.returncode != 0:
            pytest.fail(f"debootstrap failed ({result.returncode}): {_tail(result.stdout + result.stderr)}")
        changes = [arg for env in BASE_IMAGE_ENV for arg in ("--change", f"ENV {env}")]
        tar = subprocess.Popen(["tar", "-C", str(rootfs), "-c", "."], stdout=subprocess.PIPE)
        imported = subprocess.run(
            [docker.cli, "import", *changes, "--change", 'CMD ["/bin/bash"]', "-", tag],
            stdin=tar.stdout,
            capture_output=True,
            text=True,
            timeout=600,
        )
        tar.stdout.close()
        tar.wait(timeout=60)
        assert imported.returncode == 0, f"docker import failed: {imported.stderr}"
    finally:
        shutil.rmtree(rootfs, ignore_errors=True)
    return tag


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format, *args) -> None:  # noqa: A002 - the base class's signature
        pass


@dataclass
class PipSources:
    """This machine's pip sources for the build: local folders are served over HTTP on loopback."""

    build_args: dict[str, str] = field(default_factory=dict)
    secrets: dict[str, str] = field(default_factory=dict)
    servers: list[ThreadingHTTPServer] = field(default_factory=list)

    def serve(self, folder: Path) -> str:
        server = ThreadingHTTPServer(
            ("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(folder))
        )
        threading.Thread(target=server.serve_forever, daemon=True).start()
        self.servers.append(server)
        return f"http://127.0.0.1:{server.server_address[1]}/"

    def url(self, value: str, index: bool) -> str:
        """``value`` as the build sees it; an index folder is served from its parent (pages link ../../)."""
        parsed = urlparse(value)
        if parsed.scheme not in ("", "file"):
            return value
        path = Path(unquote(parsed.path) if parsed.scheme else value)
        if path.is_dir() and index:
            return self.serve(path.parent) + path.name + "/"
        if path.is_dir():
            return self.serve(path)
        return self.serve(path.parent) + path.name

    def close(self) -> None:
        for server in self.servers:
            server.shutdown()
            server.server_close()


def _pip_config() -> dict[str, str]:
    """pip's options here (environment over ``install`` over ``global``), from ``pip config list``."""
    result = _run([sys.executable, "-m", "pip", "config", "list"], timeout=60)
    found: dict[str, dict[str, str]] = {}
    for line in result.stdout.splitlines():
        match = re.match(r"^([^.=]*)\.([^=]+)='?(.*?)'?$", line.strip())
        if match:
            found.setdefault(match.group(1), {})[match.group(2)] = match.group(3)
    options: dict[str, str] = {}
    for scope in ("global", "install", ":env:"):
        options.update(found.get(scope, {}))
    return options


@pytest.fixture(scope="module")
def pip_sources(tmp_path_factory):
    """The build's pip.conf (a build secret: its loopback ports change every run, the build cache stays)."""
    options = _pip_config()
    sources = PipSources()
    conf = ["[global]"]
    for key, index in (("index-url", True), ("extra-index-url", True), ("find-links", False)):
        if options.get(key):
            conf.append(f"{key} = " + " ".join(sources.url(value, index) for value in options[key].split()))
    if options.get("trusted-host"):
        conf.append(f"trusted-host = {options['trusted-host']}")
    pip_conf = tmp_path_factory.mktemp("pip") / "pip.conf"
    pip_conf.write_text("\n".join(conf) + "\n")
    sources.secrets["pip_conf"] = str(pip_conf)
    cert = options.get("cert") or os.environ.get("PIP_CERT")
    if cert and Path(cert).is_file():
        sources.secrets["pip_cert"] = cert
    # The pinned CPU torch wheel among the local find-links: torch from pip's sources, not the PyTorch index.
    local_links = [Path(v) for v in options.get("find-links", "").split() if Path(v).is_dir()]
    if any(any(folder.glob("torch-2.13.0*.whl")) for folder in local_links):
        sources.build_args["TORCH_INDEX"] = ""
    try:
        yield sources
    finally:
        sources.close()


@dataclass
class Image:
    tag: str
    build_s: float
    size_bytes: int


@pytest.fixture(scope="module")
def project_image(docker: Docker, base_image: str, pip_sources: PipSources, tmp_path_factory):
    """The image docker-compose.yml builds (its context and Dockerfile), tagged for this run; then removed."""
    build = yaml.safe_load(COMPOSE_FILE.read_text())["services"]["grounding"]["build"]
    context = REPO_ROOT / build["context"]
    tag = f"sgnav-test:{uuid.uuid4().hex[:12]}"
    args = {"BASE_IMAGE": base_image, **pip_sources.build_args}
    argv = [*docker.build, "--network", "host", "--progress", "plain", "-f", context / build["dockerfile"]]
    argv += ["-t", tag, *(f"--build-arg={k}={v}" for k, v in args.items())]
    argv += [f"--secret=id={name},src={src}" for name, src in pip_sources.secrets.items()]
    log_path = tmp_path_factory.mktemp("build") / "build.log"
    started = time.monotonic()
    with open(log_path, "w") as log:
        result = subprocess.run(
            [*map(str, argv), str(context)],
            stdout=log,
            stderr=subprocess.STDOUT,
            timeout=BUILD_TIMEOUT_S,
            env={**os.environ, **docker.build_env},
        )
    build_s = time.monotonic() - started
    try:
        assert result.returncode == 0, (
            f"image build failed ({result.returncode}): {_tail(log_path.read_text())}"
        )
        size = int(docker("image", "inspect", "--format", "{{.Size}}", tag).stdout.strip())
        print(f"\nimage {tag}: built in {build_s:.0f} s, {size / 1e9:.2f} GB (base {base_image})")
        yield Image(tag, build_s, size)
    finally:
        docker("rmi", "--force", tag)


# ------------------------------------------------------------------------------- the loop
@dataclass
class LoopRun:
    project: str
    outcome: str
    steps: int
    commands: int
    grounded_frames: int
    exit_codes: dict[str, int]
    logs: dict[str, str]


@dataclass
class _State:
    id: str
    status: str
    exit_code: int
    restarts: int
    health: str | None
    networks: list[str]

    @classmethod
    def of(cls, info: dict) -> _State:
        state = info["State"]
        return cls(
            id=info["Id"],
            status=state["Status"],
            exit_code=state["ExitCode"],
            restarts=info.get("RestartCount", 0),
            health=(state.get("Health") or {}).get("Status"),
            networks=sorted(info["NetworkSettings"]["Networks"]),
        )

    def __str__(self) -> str:
        health = f", {self.health}" if self.health else ""
        return f"{self.status} (exit code {self.exit_code}, {self.restarts} restarts{health})"


class ComposeLoop:
    """``docker-compose -f docker-compose.yml -f OVERRIDE... up`` under a project name of its own."""

    def __init__(self, docker: Docker, image: str, overrides: list[Path]) -> None:
        self.docker = docker
        self.project = f"sgnav-test-{uuid.uuid4().hex[:8]}"
        self.label = f"label=com.docker.compose.project={self.project}"
        self.grounding_port = free_port()
        self.env = {
            **os.environ,
            "SGNAV_IMAGE": image,
            "SGNAV_ZENOH_PORT": str(free_port()),
            "SGNAV_GROUNDING_PORT": str(self.grounding_port),
        }
        files = [a for path in (COMPOSE_FILE, *overrides) for a in ("-f", str(path))]
        self.base = [*docker.compose, "--project-directory", str(REPO_ROOT), "-p", self.project, *files]

    def compose(self, *args: str, timeout: float) -> subprocess.CompletedProcess:
        return _run([*self.base, *args], timeout=timeout, env=self.env)

    def states(self) -> dict[str, _State]:
        """The state of each service's container (one docker call: the loop polls it every two seconds)."""
        ids = self.docker("ps", "-a", "-q", "--filter", self.label).stdout.split()
        found = json.loads(self.docker("inspect", *ids).stdout or "[]") if ids else []
        by_service = {info["Config"]["Labels"]["com.docker.compose.service"]: info for info in found}
        return {service: _State.of(by_service[service]) for service in SERVICES if service in by_service}

    def logs(self, states: dict[str, _State]) -> dict[str, str]:
        logs = {}
        for service, state in states.items():
            result = self.docker("logs", state.id, timeout=60)
            logs[service] = result.stdout + result.stderr
        return logs

    def resources_left(self) -> list[str]:
        containers = self.docker("ps", "-a", "-q", "--filter", self.label).stdout.split()
        networks = self.docker("network", "ls", "-q", "--filter", self.label).stdout.split()
        return containers + networks

    def down(self) -> None:
        down = self.compose("down", "--remove-orphans", "--timeout", str(STOP_TIMEOUT_S), timeout=180)
        left = self.resources_left()
        assert down.returncode == 0 and not left, f"compose down: {down.stderr}; left: {left}"


def _failure(what: str, service: str | None, states: dict[str, _State], logs: dict[str, str]) -> str:
    """A failed run's message: what went wrong, every container's state, the failed service's log first."""
    lines = [what, "containers: " + ("; ".join(f"{s}: {st}" for s, st in states.items()) or "none")]
    order = ([service] if service in logs else []) + [s for s in logs if s != service]
    for name in order:
        chars = LOG_TAIL_CHARS if name == service else LOG_TAIL_CHARS // 4
        lines.append(f"----- log of {name} -----\n{_tail(logs[name].strip(), chars)}")
    return "\n".join(lines)


def _failed_service(states: dict[str, _State]) -> str | None:
    """A service that crashed, restarted, turned unhealthy or stopped (the simulator may exit with 0)."""
    for service, state in states.items():
        stopped = state.status in ("exited", "dead") and not (service == "sim" and state.exit_code == 0)
        if state.restarts > 0 or stopped or state.health == "unhealthy":
            return service
    return None


def check_loop(docker: Docker, image: str, overrides: list[Path]) -> LoopRun:
    """Run the compose loop for its one episode; AssertionError (with the culprit's log) unless all went well.

    Well: ``up`` succeeds (the router and the grounding server pass their health checks, the grounding
    server's on /readyz), every service runs in its own container on the project's network, none
    restarts or stops before the simulator ends its episode with "success" and exits with 0, the
    grounding server answers /readyz on its published port, the controller sent commands and grounded
    frames, every service stops with exit code 0 when compose stops it, and ``down`` leaves no container
    or network behind.
    """
    loop = ComposeLoop(docker, image, overrides)
    states: dict[str, _State] = {}
    try:
        up = loop.compose("up", "--detach", "--no-build", timeout=300)
        states = loop.states()
        if up.returncode != 0:
            culprit = _failed_service(states)
            raise AssertionError(
                _failure(
                    f"compose up failed ({up.returncode}): {_tail(up.stderr, 2000)}",
                    culprit,
                    states,
                    loop.logs(states),
                )
            )
        readyz = None
        states = loop.states()

        def episode_ended() -> bool:
            nonlocal readyz, states
            states = loop.states()
            culprit = _failed_service(states) or next((s for s in SERVICES if s not in states), None)
            if culprit is not None:
                raise AssertionError(_failure(f"{culprit} failed", culprit, states, loop.logs(states)))
            if readyz is None and states["grounding"].health == "healthy":
                import httpx

                readyz = httpx.get(f"http://127.0.0.1:{loop.grounding_port}/readyz", timeout=5).status_code
            return states["sim"].status == "exited"

        wait_until(
            episode_ended,
            EPISODE_TIMEOUT_S,
            "the episode's end (the sim container exits)",
            poll_s=2.0,
            detail=lambda: _failure("no episode end", "sim", states, loop.logs(states)),
        )
        stop = loop.compose("stop", "--timeout", str(STOP_TIMEOUT_S), timeout=180)
        states = loop.states()
        logs = loop.logs(states)
        assert stop.returncode == 0, _failure(f"compose stop failed: {stop.stderr}", None, states, logs)
        assert readyz == 200, _failure(
            f"GET /readyz on the published port: {readyz}", "grounding", states, logs
        )
        network = f"{loop.project}_default"
        assert len({s.id for s in states.values()}) == len(SERVICES), states
        for service, state in states.items():
            assert state.networks == [network], _failure(
                f"{service} on {state.networks}", service, states, logs
            )
            assert state.restarts == 0 and state.exit_code == 0, _failure(
                f"{service} stopped with exit code {state.exit_code} ({state.restarts} restarts)",
                service,
                states,
                logs,
            )
        episodes = EPISODE_LINE.findall(logs["sim"])
        assert len(episodes) == 1, _failure(
            f"episodes in the simulator's log: {episodes}", "sim", states, logs
        )
        _, outcome, steps = episodes[0]
        assert outcome == "success", _failure(f"episode outcome {outcome!r}", "sim", states, logs)
        control = CONTROL_LINE.findall(logs["controller"])
        assert control and int(control[-1][0]) > 0 and int(control[-1][1]) > 0, _failure(
            "the controller reported no commands or no grounded frames", "controller", states, logs
        )
        return LoopRun(
            project=loop.project,
            outcome=outcome,
            steps=int(steps),
            commands=int(control[-1][0]),
            grounded_frames=int(control[-1][1]),
            exit_codes={s: st.exit_code for s, st in states.items()},
            logs=logs,
        )
    finally:
        loop.down()


@pytest.mark.timeout(BUILD_TIMEOUT_S + 2 * EPISODE_TIMEOUT_S)
def test_compose_up_runs_the_seeded_task1_episode_to_success(docker: Docker, project_image: Image) -> None:
    started = time.monotonic()
    run = check_loop(docker, project_image.tag, [TEST_OVERRIDE])
    print(
        f"\ncompose loop {run.project}: {run.outcome} after {run.steps} steps, {run.commands} commands, "
        f"{run.grounded_frames} grounded frames, exit codes {run.exit_codes}, "
        f"{time.monotonic() - started:.0f} s"
    )
    assert run.outcome == "success"


@pytest.mark.timeout(2 * EPISODE_TIMEOUT_S)
def test_a_broken_service_fails_the_check_with_its_log(
    docker: Docker, project_image: Image, tmp_path
) -> None:
    broken = tmp_path / "compose.broken.yml"
    broken.write_text(
        yaml.safe_dump({"services": {"controller": {"command": ["sgnav", "control", "drive"]}}})
    )
    with pytest.raises(AssertionError) as failure:
        check_loop(docker, project_image.tag, [TEST_OVERRIDE, broken])
    message = str(failure.value)
    assert message.startswith("controller failed"), message
    # The controller's own log (typer's usage error) is in the message, first among the logs.
    assert "----- log of controller -----" in message and "No such command 'drive'" in message, message
