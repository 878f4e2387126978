"""``sgnav models download`` against a real HTTP server speaking the Hub's file protocol.

No Hub is reachable here, so a small local server publishes the tiny test models under Hub ids;
huggingface_hub downloads them over HTTP into a cache, and the ``hf`` backend then loads them by
Hub id from that cache with downloads disabled: the path a user takes.
"""

from __future__ import annotations

import hashlib
import json
import socket
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pytest

pytest.importorskip("transformers")

from grounding_service.backends.hf import HFBackend  # noqa: E402
from grounding_service.backends.hf_config import HFBackendConfig  # noqa: E402
from grounding_service.backends.hf_download import FOREIGN_WEIGHTS  # noqa: E402
from grounding_service.models_cli import run_download  # noqa: E402
from services.errors import ConfigError, ServiceUnavailableError  # noqa: E402
from sgnav.cli import main  # noqa: E402
from tests.hf_tiny import build_tiny_clip, build_tiny_grounding_dino  # noqa: E402

DETECTOR_ID = "test-org/tiny-grounding-dino"
CLIP_ID = "test-org/tiny-clip"
COMMIT = "0123456789abcdef0123456789abcdef01234567"


class _HubHandler(BaseHTTPRequestHandler):
    """Serves ``server.repos`` ({repo id: directory}) the way huggingface_hub reads the Hub."""

    server: _Hub

    def log_message(self, *args: object) -> None:  # keep test output quiet
        pass

    def _send(
        self, status: int, body: bytes = b"", headers: dict[str, str] | None = None, head: bool = False
    ):
        self.send_response(status)
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _route(self, head: bool) -> None:
        path = unquote(urlparse(self.path).path)
        self.server.requests.append(path)
        parts = path.strip("/").split("/")
        if parts[:2] == ["api", "models"] and len(parts) >= 6:
            repo, kind = "/".join(parts[2:4]), parts[4]
            if repo not in self.server.repos:
                self._send(404, b'{"error": "Repository not found"}', {"X-Error-Code": "RepoNotFound"}, head)
                return
            files = self.server.files(repo)
            if kind == "revision":
                body = {"id": repo, "sha": COMMIT, "siblings": [{"rfilename": name} for name in files]}
            else:  # tree
                body = [
                    {"type": "file", "path": name, "size": len(data), "oid": hashlib.sha1(data).hexdigest()}
                    for name, data in files.items()
                ]
            self._send(200, json.dumps(body).encode(), {"Content-Type": "application/json"}, head)
            return
        if len(parts) >= 5 and parts[2] == "resolve":
            repo, name = "/".join(parts[:2]), "/".join(parts[4:])
            data = self.server.files(repo).get(name) if repo in self.server.repos else None
            if data is None:
                self._send(404, b"", {"X-Error-Code": "EntryNotFound"}, head)
                return
            etag = hashlib.sha1(data).hexdigest()
            self._send(200, data, {"X-Repo-Commit": COMMIT, "ETag": f'"{etag}"'}, head)
            return
        self._send(404, b"", {}, head)

    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        self._route(head=False)

    def do_HEAD(self) -> None:  # noqa: N802
        self._route(head=True)


class _Hub(ThreadingHTTPServer):
    def __init__(self, repos: dict[str, Path]) -> None:
        super().__init__(("127.0.0.1", 0), _HubHandler)
        self.repos = repos
        self.requests: list[str] = []

    def files(self, repo: str) -> dict[str, bytes]:
        root = self.repos[repo]
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Iterator[_Hub]:
    root = tmp_path_factory.mktemp("hub-repos")
    detector = build_tiny_grounding_dino(root / "dino")
    # A TensorFlow copy of the weights and a pickle beside the safetensors: the download skips both.
    (detector / "tf_model.h5").write_bytes(b"not needed")
    (detector / "pytorch_model.bin").write_bytes(b"redundant with model.safetensors")
    server = _Hub({DETECTOR_ID: detector, CLIP_ID: build_tiny_clip(root / "clip")})
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()
    thread.join(timeout=5)


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_download_fills_the_cache_and_the_backend_loads_by_hub_id(hub: _Hub, tmp_path: Path, capsys) -> None:
    cache = tmp_path / "cache"
    results = run_download(detector=DETECTOR_ID, clip=CLIP_ID, cache_dir=cache, endpoint=hub.url)
    assert [(r.field, r.repo_id) for r in results] == [("detector", DETECTOR_ID), ("clip", CLIP_ID)]
    detector_files = {p.name for p in results[0].path.iterdir()}
    assert {"config.json", "model.safetensors", "processor_config.json", "tokenizer.json"} <= detector_files
    assert "tf_model.h5" not in detector_files and "pytorch_model.bin" not in detector_files
    assert any(f.endswith("h5") for f in FOREIGN_WEIGHTS)
    out = capsys.readouterr().out
    assert f"cache_dir: {cache}" in out and f"detector: {DETECTOR_ID}" in out

    served = len(hub.requests)
    config = HFBackendConfig(
        detector=DETECTOR_ID, clip=CLIP_ID, cache_dir=str(cache), device="cpu", dino_box_threshold=0.05
    )
    backend = HFBackend(config)
    backend.warmup()
    image = np.random.default_rng(3).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    plus, _ = backend.detect(image, ["yellow boat"], ["pier"])
    assert plus and backend.verify(image, [plus[0].box], ["yellow boat"]).shape == (1, 1)
    assert len(hub.requests) == served  # loading read the cache only: no request reached the server


def test_local_dir_gives_plain_directories_for_the_config(hub: _Hub, tmp_path: Path, capsys) -> None:
    results = run_download(
        detector=DETECTOR_ID,
        clip=CLIP_ID,
        cache_dir=tmp_path / "cache",
        local_dir=tmp_path / "models",
        endpoint=hub.url,
    )
    assert [r.path for r in results] == [
        tmp_path / "models" / "tiny-grounding-dino",
        tmp_path / "models" / "tiny-clip",
    ]
    out = capsys.readouterr().out
    assert f"detector: {tmp_path / 'models' / 'tiny-grounding-dino'}" in out
    config = HFBackendConfig(detector=str(results[0].path), clip=str(results[1].path), device="cpu")
    assert HFBackend(config).embed_text(["boat"]).shape == (1, 16)


def test_unknown_model_id_is_a_config_error(hub: _Hub, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--detector 'test-org/no-such-model': not a model on the Hub"):
        run_download(detector="test-org/no-such-model", clip=CLIP_ID, cache_dir=tmp_path, endpoint=hub.url)


def test_offline_gives_one_clear_line_and_exit_code_2(tmp_path: Path, capsys) -> None:
    endpoint = f"http://127.0.0.1:{_closed_port()}"
    with pytest.raises(ServiceUnavailableError, match="cannot reach .* on a machine with internet"):
        run_download(cache_dir=tmp_path / "cache", endpoint=endpoint)
    with pytest.raises(SystemExit) as exit_info:
        main(["models", "download", "--cache-dir", str(tmp_path / "cache"), "--endpoint", endpoint])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: cannot reach") and "IDEA-Research/grounding-dino-tiny" in err
    assert "\n" not in err
    assert not any((tmp_path / "cache").rglob("*.safetensors"))


def test_malformed_id_is_rejected_before_any_request(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"--clip 'not a/valid//id': not a Hub model id"):
        run_download(clip="not a/valid//id", cache_dir=tmp_path, endpoint="http://127.0.0.1:9")
