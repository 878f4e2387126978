"""The hf grounding actor pool of ``sgnav eval --ray --backend hf`` (tiny random-weight models, CPU).

Checks that a :class:`RemoteBackend` answers exactly as the in-process backend, that concurrent
verifications are batched into one CLIP pass with the per-request results, and that an Exp-5
evaluation grounded through the actor writes the rows of a local hf run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("transformers")

import torch  # noqa: E402
import yaml  # noqa: E402

from grounding_service.backends.hf import HFBackend  # noqa: E402
from grounding_service.backends.hf_config import HFBackendConfig  # noqa: E402
from services.ray_cluster import RaySettings  # noqa: E402
from sgnav.evaluation.config import EvalConfig  # noqa: E402
from sgnav.evaluation.ray_backend import RayOptions  # noqa: E402
from sgnav.evaluation.ray_grounding import (  # noqa: E402
    RemoteBackend,
    start_grounding_pool,
    stop_grounding_pool,
    verify_batch,
)
from sgnav.evaluation.runner import run  # noqa: E402
from tests.hf_tiny import tiny_hf_settings  # noqa: E402

SCRIPTED = "sgnav.evaluation.scripted:load"


@pytest.fixture(scope="module")
def hf_settings(tmp_path_factory: pytest.TempPathFactory) -> dict:
    torch.set_num_threads(1)
    return tiny_hf_settings(tmp_path_factory.mktemp("hf-ray"))


@pytest.fixture(scope="module")
def grounding_yaml(hf_settings: dict, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("hf-config") / "grounding.yaml"
    path.write_text(yaml.safe_dump({"hf": hf_settings}))
    return path


@pytest.fixture(scope="module")
def local_ray():
    ray.init(
        address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False
    )
    yield ray
    ray.shutdown()


def _frames() -> list[np.ndarray]:
    frames = []
    for shift in range(4):
        image = np.zeros((120, 160, 3), dtype=np.uint8)
        image[:40] = (150, 190, 230)
        image[40:] = (30, 70, 110)
        image[70:90, 40 + 10 * shift : 90 + 10 * shift] = (230, 200, 30)
        frames.append(image)
    return frames


BOXES = [(40.0, 70.0, 90.0, 90.0), (10.0, 50.0, 60.0, 100.0), (100.0, 20.0, 150.0, 60.0)]
PROMPTS = ["yellow patrol boat", "boat", "pier"]


def test_batched_verification_equals_one_request_at_a_time(hf_settings):
    backend = HFBackend(HFBackendConfig(**hf_settings))
    requests = [(frame, BOXES[: 1 + i % 3], PROMPTS) for i, frame in enumerate(_frames())]
    requests.append((_frames()[0], [], PROMPTS))  # no boxes: an empty answer in the batch
    batched = verify_batch(backend, requests)
    for request, result in zip(requests, batched, strict=True):
        single = backend.verify(*request)
        assert result.shape == single.shape
        np.testing.assert_allclose(result, single, atol=1e-5)


def test_remote_backend_answers_as_the_local_one(local_ray, hf_settings, grounding_yaml):
    kwargs = {"backend": "hf", "grounding_config": grounding_yaml, "policy_factory": SCRIPTED}
    pool = start_grounding_pool(local_ray, kwargs, RaySettings())
    try:
        remote = RemoteBackend(pool.pick(), pool.info)
        backend = HFBackend(HFBackendConfig(**hf_settings))
        frame = _frames()[1]
        assert remote.name == "hf" and pool.info["device"] == "cpu"
        near = remote.detect(frame, ["yellow boat"], ["pier"])
        here = backend.detect(frame, ["yellow boat"], ["pier"])
        assert [(d.phrase, d.negative) for d in near[0] + near[1]] == [
            (d.phrase, d.negative) for d in here[0] + here[1]
        ]
        for a, b in zip(near[0] + near[1], here[0] + here[1], strict=True):
            np.testing.assert_allclose(a.box, b.box, atol=1e-4)
        np.testing.assert_allclose(remote.embed_text(PROMPTS), backend.embed_text(PROMPTS), atol=1e-6)
        # eight workers' verifications at once: fewer CLIP passes than requests, the same answers
        handle = pool.pick()
        refs = [handle.verify.remote(f, BOXES, PROMPTS) for f in _frames() * 2]
        answers = local_ray.get(refs)
        for frame, answer in zip(_frames() * 2, answers, strict=True):
            np.testing.assert_allclose(answer, backend.verify(frame, BOXES, PROMPTS), atol=1e-5)
        stats = local_ray.get(handle.stats.remote())
        assert stats["requests"] == 8 and stats["batches"] < 8, stats
    finally:
        stop_grounding_pool(local_ray, pool)


def test_exp5_through_the_grounding_actor_writes_the_local_rows(local_ray, grounding_yaml, tmp_path):
    def config(out: Path) -> EvalConfig:
        return EvalConfig(
            experiments=["exp5"],
            episodes=1,
            seeds=(0,),
            out=out,
            backend="hf",
            grounding_config=grounding_yaml,
            policy_factory=SCRIPTED,
            max_episode_steps=30,
            plots=False,
            gallery=False,
            progress=False,
        )

    local = run(config(tmp_path / "local"))
    remote = run(config(tmp_path / "ray"), ray=RayOptions())
    assert local.complete and remote.complete and remote.new_episodes == local.new_episodes > 0
    assert (tmp_path / "ray" / "exp5.csv").read_bytes() == (tmp_path / "local" / "exp5.csv").read_bytes()


def test_missing_weights_stop_the_run_in_one_line(local_ray, tmp_path):
    from services.errors import ModelNotFoundError

    config_path = tmp_path / "grounding.yaml"
    hf = HFBackendConfig(cache_dir=str(tmp_path / "empty-cache"), device="cpu")
    config_path.write_text(yaml.safe_dump({"hf": hf.model_dump()}), encoding="utf-8")
    config = EvalConfig(
        experiments=["exp5"],
        episodes=1,
        seeds=(0,),
        out=tmp_path / "out",
        backend="hf",
        grounding_config=config_path,
        policy_factory=SCRIPTED,
        max_episode_steps=30,
        plots=False,
        gallery=False,
        progress=False,
    )
    with pytest.raises(ModelNotFoundError, match="grounding actor") as error:
        run(config, ray=RayOptions())
    assert "\n" not in str(error.value)
    assert not list((tmp_path / "out").glob("episodes/*/*.json"))  # no episode record
