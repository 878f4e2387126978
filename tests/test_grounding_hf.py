"""The ``hf`` backend on tiny random GroundingDINO / OWLv2 / CLIP models loaded via ``from_pretrained``.

Random weights say nothing about what the models see, so these tests check the bookkeeping against
an independent computation with the same model: phrase spans, assignment, flags, chunking, crops,
the text cache, shapes and ranges, and the errors for missing weights.
"""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("transformers")
import torch  # noqa: E402

from grounding_service.backends.base import GroundingBackend  # noqa: E402
from grounding_service.backends.hf import HFBackend  # noqa: E402
from grounding_service.backends.hf_config import HFBackendConfig  # noqa: E402
from grounding_service.backends.hf_detect import build_phrases, normalize_phrase  # noqa: E402
from grounding_service.backends.hf_verify import crop_window  # noqa: E402
from services.errors import InputError, ModelNotFoundError  # noqa: E402
from services.geometry import iou  # noqa: E402
from tests.hf_tiny import build_tiny_clip, build_tiny_grounding_dino, build_tiny_owlv2  # noqa: E402

POSITIVE = ["Yellow patrol boat", "patrol boat."]
NEGATIVE = ["pier", "red buoy", "wave", "patrol boat"]  # "patrol boat" is in both: it stays positive
#: Low enough that the random models keep many boxes, so the checks below have something to check.
LOW_THRESHOLD = 0.05


@pytest.fixture(scope="module")
def model_dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("hf-models")
    return {
        "dino": build_tiny_grounding_dino(root / "dino"),
        "clip": build_tiny_clip(root / "clip"),
        "owl": build_tiny_owlv2(root / "owl"),
    }


@pytest.fixture(scope="module")
def backend(model_dirs: dict[str, Path]) -> HFBackend:
    config = HFBackendConfig(
        detector=str(model_dirs["dino"]),
        clip=str(model_dirs["clip"]),
        dino_box_threshold=LOW_THRESHOLD,
        nms_iou=1.0,
        max_detections=900,
        device="cpu",
    )
    hf = HFBackend(config)
    hf.warmup()
    return hf


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return np.random.default_rng(7).integers(0, 256, (90, 160, 3), dtype=np.uint8)


def _reference_assignment(
    model_dir: Path, image: np.ndarray, phrases: list[str]
) -> dict[int, tuple[int, float]]:
    """Per query: (phrase index, score), from the processor's own tokenisation of the caption."""
    from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

    processor = AutoProcessor.from_pretrained(model_dir)
    model = AutoModelForZeroShotObjectDetection.from_pretrained(model_dir).eval()
    caption = " ".join(f"{p}." for p in phrases)
    inputs = processor(images=image, text=caption, return_tensors="pt")
    offsets = processor.tokenizer(caption, return_offsets_mapping=True)["offset_mapping"]
    starts, position = [], 0
    for p in phrases:
        starts.append((position, position + len(p)))
        position += len(p) + 2
    with torch.no_grad():
        probs = torch.sigmoid(model(**inputs).logits[0])
    result = {}
    for query in range(probs.shape[0]):
        best = (-1, -1.0)
        for k, (a, b) in enumerate(starts):
            tokens = [i for i, (s, e) in enumerate(offsets) if e > s and s >= a and e <= b]
            score = float(probs[query, tokens].max())
            if score > best[1]:
                best = (k, score)
        result[query] = best
    return result


def test_matches_the_backend_protocol(backend: HFBackend) -> None:
    assert isinstance(backend, GroundingBackend)
    assert backend.name == "hf"
    for method in ("detect", "verify", "embed_text", "warmup"):
        ours = inspect.signature(getattr(HFBackend, method))
        theirs = inspect.signature(getattr(GroundingBackend, method))
        assert list(ours.parameters) == list(theirs.parameters), method


def test_detect_assigns_each_box_to_its_best_phrase(backend: HFBackend, model_dirs, image) -> None:
    plus, minus = backend.detect(image, POSITIVE, NEGATIVE)
    assert plus and minus, "the random model at a low threshold should give boxes of both sets"
    phrases = build_phrases(POSITIVE, NEGATIVE)
    reference = _reference_assignment(model_dirs["dino"], image, [p.text for p in phrases])
    height, width = image.shape[:2]
    for detection in plus + minus:
        x1, y1, x2, y2 = detection.box
        assert 0 <= x1 < x2 <= width and 0 <= y1 < y2 <= height
        assert detection.score >= LOW_THRESHOLD
        expected_phrase, expected_score = reference[detection.extras["query"]]
        assert detection.phrase == phrases[expected_phrase].original
        assert detection.score == pytest.approx(expected_score, abs=1e-4)
    assert {d.phrase for d in plus} <= set(POSITIVE)
    assert {d.phrase for d in minus} <= {"pier", "red buoy", "wave"}
    assert all(not d.negative for d in plus) and all(d.negative for d in minus)
    # Every query above threshold appears exactly once (NMS is off here): one phrase per box.
    queries = [d.extras["query"] for d in plus + minus]
    assert len(queries) == len(set(queries))
    assert sorted(queries) == sorted(q for q, (_, s) in reference.items() if s >= LOW_THRESHOLD)


def test_thresholds_and_caps_apply(model_dirs, image) -> None:
    base = dict(detector=str(model_dirs["dino"]), clip=str(model_dirs["clip"]), device="cpu")
    loose = HFBackend(
        HFBackendConfig(**base, dino_box_threshold=LOW_THRESHOLD, nms_iou=1.0, max_detections=900)
    )
    plus, minus = loose.detect(image, POSITIVE, NEGATIVE)
    scores = sorted((d.score for d in plus + minus), reverse=True)
    cut = scores[len(scores) // 2]
    strict = HFBackend(HFBackendConfig(**base, dino_box_threshold=cut, nms_iou=1.0, max_detections=900))
    s_plus, s_minus = strict.detect(image, POSITIVE, NEGATIVE)
    assert len(s_plus + s_minus) == sum(s >= cut for s in scores)
    capped = HFBackend(HFBackendConfig(**base, dino_box_threshold=LOW_THRESHOLD, max_detections=3))
    c_plus, c_minus = capped.detect(image, POSITIVE, NEGATIVE)
    assert len(c_plus + c_minus) == 3
    assert all(d.score >= scores[2] - 1e-6 for d in c_plus + c_minus)


def test_nms_keeps_one_of_overlapping_boxes_of_a_phrase(model_dirs, image) -> None:
    config = HFBackendConfig(
        detector=str(model_dirs["dino"]),
        clip=str(model_dirs["clip"]),
        device="cpu",
        dino_box_threshold=LOW_THRESHOLD,
        nms_iou=0.3,
        max_detections=900,
    )
    plus, minus = HFBackend(config).detect(image, POSITIVE, NEGATIVE)
    for group in (plus, minus):
        for i, a in enumerate(group):
            for b in group[i + 1 :]:
                if a.phrase == b.phrase:
                    assert iou(a.box, b.box) <= 0.3 + 1e-9


def test_long_prompt_sets_split_into_chunks_under_the_token_limit(model_dirs, image) -> None:
    config = HFBackendConfig(
        detector=str(model_dirs["dino"]),
        clip=str(model_dirs["clip"]),
        device="cpu",
        dino_box_threshold=LOW_THRESHOLD,
        max_text_tokens=24,
        nms_iou=1.0,
        max_detections=900,
    )
    hf = HFBackend(config)
    positive = ["yellow patrol boat", "small yellow boat on the water"]
    negative = ["pier", "red buoy", "green marker", "wave", "white ship", "harbour crane", "dock ladder"]
    chunks = hf.caption_chunks(positive, negative)
    assert len(chunks) > 1
    assert [p for chunk in chunks for p in chunk] == positive + negative  # all, once, in order
    tokenizer = hf._loaded().detector_processor.tokenizer
    for chunk in chunks:
        caption = " ".join(f"{normalize_phrase(p)}." for p in chunk)
        assert len(tokenizer(caption)["input_ids"]) <= 24
    plus, minus = hf.detect(image, positive, negative)
    by_chunk = {i: set(chunk) for i, chunk in enumerate(chunks)}
    seen_chunks = {d.extras["chunk"] for d in plus + minus}
    assert len(seen_chunks) > 1
    for detection in plus + minus:
        assert detection.phrase in by_chunk[detection.extras["chunk"]]
        assert detection.negative == (detection.phrase in negative)


def test_a_phrase_longer_than_the_budget_is_cut_to_fit(model_dirs, image) -> None:
    config = HFBackendConfig(
        detector=str(model_dirs["dino"]),
        clip=str(model_dirs["clip"]),
        device="cpu",
        dino_box_threshold=LOW_THRESHOLD,
        max_text_tokens=16,
    )
    hf = HFBackend(config)
    long_description = "yellow patrol boat " * 20
    phrases = build_phrases([long_description], ["pier"])
    chunks, token_ids = hf._chunks(hf._loaded(), phrases)
    # Each word is one token here: 16 - [CLS] - [SEP] - the dot leaves 13 words.
    assert len(token_ids[0]) == 13
    decoded = hf._loaded().detector_processor.tokenizer.decode(token_ids[0])
    assert decoded == " ".join(long_description.split()[:13])
    assert chunks == [[0], [1]]
    plus, _ = hf.detect(image, [long_description], ["pier"])
    assert plus and all(d.phrase == long_description for d in plus)


def test_empty_prompts_and_bad_images(backend: HFBackend, image) -> None:
    assert backend.detect(image, [], []) == ([], [])
    assert backend.detect(image, [" . ", ""], ["?"]) == ([], [])
    with pytest.raises(InputError, match="HxWx3"):
        backend.detect(image[..., 0], ["boat"], [])
    with pytest.raises(InputError, match="uint8"):
        backend.detect(image.astype(np.float32), ["boat"], [])
    with pytest.raises(InputError, match="zero-size"):
        backend.verify(image[:0], [(0, 0, 1, 1)], ["boat"])
    with pytest.raises(InputError, match="x2 < x1"):
        backend.verify(image, [(10, 10, 5, 20)], ["boat"])


def test_verify_matches_clip_on_the_widened_crops(backend: HFBackend, model_dirs, image) -> None:
    from transformers import CLIPModel, CLIPProcessor

    boxes = [(10.0, 20.0, 60.0, 70.0), (100.0, 5.0, 102.0, 7.0), (150.0, 80.0, 160.0, 90.0)]
    prompts = ["yellow boat", "red buoy", "pier"]
    similarity = backend.verify(image, boxes, prompts)
    assert similarity.shape == (3, 3) and similarity.dtype == np.float32
    assert np.all(similarity >= -1.0) and np.all(similarity <= 1.0)
    processor = CLIPProcessor.from_pretrained(model_dirs["clip"])
    model = CLIPModel.from_pretrained(model_dirs["clip"]).eval()
    config = backend.config
    patches = []
    for box in boxes:
        x1, y1, x2, y2 = crop_window(
            box, (image.shape[1], image.shape[0]), config.crop_margin, config.min_crop_px
        )
        patches.append(image[y1:y2, x1:x2])
    with torch.no_grad():
        img = model.get_image_features(**processor(images=patches, return_tensors="pt")).pooler_output
        txt = model.get_text_features(
            **processor.tokenizer(prompts, padding=True, return_tensors="pt")
        ).pooler_output
    expected = torch.nn.functional.normalize(img, dim=-1) @ torch.nn.functional.normalize(txt, dim=-1).T
    np.testing.assert_allclose(similarity, expected.numpy(), atol=1e-5)
    assert backend.verify(image, [], prompts).shape == (0, 3)


def test_crop_window_widens_small_boxes_and_clips_to_the_image() -> None:
    assert crop_window((100, 50, 102, 52), (640, 480), margin=0.0, min_side=10) == (96, 46, 106, 56)
    left, top, right, bottom = crop_window((100, 100, 200, 150), (640, 480), margin=0.1, min_side=10)
    assert (left, top, right, bottom) == (90, 95, 210, 155)
    assert crop_window((0, 0, 3, 3), (640, 480), margin=0.0, min_side=10) == (0, 0, 7, 7)
    assert crop_window((638, 478, 640, 480), (640, 480), margin=0.0, min_side=10) == (634, 474, 640, 480)
    assert crop_window((5, 5, 5, 5), (8, 8), margin=0.5, min_side=1) == (4, 4, 6, 6)


def test_text_features_are_cached_per_prompt_tuple(model_dirs, image) -> None:
    config = HFBackendConfig(
        detector=str(model_dirs["dino"]), clip=str(model_dirs["clip"]), device="cpu", text_cache_size=2
    )
    hf = HFBackend(config)
    box = [(10.0, 10.0, 50.0, 50.0)]
    first = hf.verify(image, box, ["yellow boat", "boat"])
    misses = hf.text_cache.misses
    again = hf.verify(image, box, ["yellow boat", "boat"])
    assert hf.text_cache.hits == 1 and hf.text_cache.misses == misses
    np.testing.assert_array_equal(first, again)
    hf.verify(image, box, ["boat", "yellow boat"])  # another tuple: a miss
    hf.verify(image, box, ["pier"])  # a third tuple evicts the least recently used
    assert len(hf.text_cache) == 2
    hf.verify(image, box, ["yellow boat", "boat"])
    assert hf.text_cache.misses == misses + 3


def test_embed_text_is_unit_norm_and_separates_texts(backend: HFBackend) -> None:
    embeddings = backend.embed_text(["yellow boat", "red buoy", "yellow boat"])
    assert embeddings.shape == (3, 16) and embeddings.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(embeddings, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(embeddings[0], embeddings[2], atol=1e-6)
    assert float(embeddings[0] @ embeddings[1]) < 0.999
    assert backend.embed_text([]).shape == (0, 16)


def test_owlv2_detector_assigns_each_box_to_its_best_query(model_dirs, image) -> None:
    from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

    config = HFBackendConfig(
        detector=str(model_dirs["owl"]),
        detector_kind="owlv2",
        clip=str(model_dirs["clip"]),
        owlv2_box_threshold=0.01,
        nms_iou=1.0,
        max_detections=900,
        device="cpu",
    )
    plus, minus = HFBackend(config).detect(image, POSITIVE, NEGATIVE)
    assert plus or minus
    phrases = build_phrases(POSITIVE, NEGATIVE)
    processor = AutoProcessor.from_pretrained(model_dirs["owl"])
    model = AutoModelForZeroShotObjectDetection.from_pretrained(model_dirs["owl"]).eval()
    inputs = processor(text=[[p.text for p in phrases]], images=image, return_tensors="pt")
    with torch.no_grad():
        outputs = model(**inputs)
    reference = processor.post_process_grounded_object_detection(
        outputs, threshold=0.01, target_sizes=[image.shape[:2]]
    )[0]
    height, width = image.shape[:2]
    boxes = reference["boxes"].clamp(min=0).numpy()
    boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(max=width)
    boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(max=height)
    sides = np.minimum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    expected = sorted(
        (s, label)
        for s, label, side in zip(
            reference["scores"].tolist(), reference["labels"].tolist(), sides, strict=True
        )
        if side >= config.min_box_px
    )[::-1]
    got = sorted(((d.score, d.phrase) for d in plus + minus), reverse=True)
    for (score, label), (our_score, phrase) in zip(expected, got, strict=True):
        assert our_score == pytest.approx(score, abs=1e-5)
        assert phrase == phrases[label].original
    assert all(not d.negative for d in plus) and all(d.negative for d in minus)


def test_missing_local_directory_names_the_fix(tmp_path: Path, model_dirs) -> None:
    config = HFBackendConfig(detector=str(tmp_path / "nowhere"), clip=str(model_dirs["clip"]), device="cpu")
    with pytest.raises(ModelNotFoundError, match=r"hf\.detector = .*nowhere.*no such model directory"):
        HFBackend(config).warmup()


def test_missing_hub_model_says_how_to_download(tmp_path: Path, model_dirs) -> None:
    config = HFBackendConfig(
        clip=str(model_dirs["clip"]), cache_dir=str(tmp_path / "empty-cache"), device="cpu"
    )
    with pytest.raises(ModelNotFoundError) as error:
        HFBackend(config).detect(np.zeros((32, 32, 3), np.uint8), ["boat"], [])
    message = str(error.value)
    assert "IDEA-Research/grounding-dino-tiny" in message
    assert "sgnav models download --detector IDEA-Research/grounding-dino-tiny" in message
    assert "local directory" in message and "\n" not in message


def test_directory_without_weights_or_of_the_wrong_kind(tmp_path: Path, model_dirs) -> None:
    (tmp_path / "empty").mkdir()
    config = HFBackendConfig(detector=str(model_dirs["dino"]), clip=str(tmp_path / "empty"), device="cpu")
    with pytest.raises(ModelNotFoundError, match=r"hf\.clip = .*empty"):
        HFBackend(config).warmup()
    wrong = HFBackendConfig(detector=str(model_dirs["owl"]), clip=str(model_dirs["clip"]), device="cpu")
    with pytest.raises(ModelNotFoundError, match="detector_kind"):
        HFBackend(wrong).warmup()


def test_device_and_precision_resolution() -> None:
    from grounding_service.backends.hf_loading import resolve_device, resolve_dtype
    from services.errors import ConfigError

    assert resolve_device("cpu") == "cpu"
    if torch.cuda.is_available():
        assert resolve_device("auto") == "cuda" and resolve_device("cuda") == "cuda"
    else:
        with pytest.raises(ConfigError, match=r"hf\.device = 'cuda'.*not available"):
            resolve_device("cuda")
        assert resolve_device("auto") in ("mps", "cpu")
    assert resolve_dtype("cuda", fp16=True) == torch.float16
    assert resolve_dtype("cuda:1", fp16=False) == torch.float32
    assert resolve_dtype("cpu", fp16=True) == torch.float32  # fp16 is a CUDA-only setting


def test_config_validation_and_defaults() -> None:
    from services.config import validate
    from services.errors import ConfigError

    default = HFBackendConfig()
    assert (default.detector, default.clip) == (
        "IDEA-Research/grounding-dino-tiny",
        "openai/clip-vit-base-patch32",
    )
    assert default.box_threshold == default.dino_box_threshold
    owl = HFBackendConfig(detector_kind="owlv2")
    assert (
        owl.detector == "google/owlv2-base-patch16-ensemble" and owl.box_threshold == owl.owlv2_box_threshold
    )
    with pytest.raises(ConfigError, match=r"field 'device' = 'gpu'"):
        validate(HFBackendConfig, {"device": "gpu"}, "grounding.yaml")
    with pytest.raises(ConfigError, match=r"field 'dino_box_threshold' = 1.5"):
        validate(HFBackendConfig, {"dino_box_threshold": 1.5}, "grounding.yaml")
    with pytest.raises(ConfigError, match=r"field 'box_thresh'"):
        validate(HFBackendConfig, {"box_thresh": 0.3}, "grounding.yaml")


def test_half_precision_path_runs(model_dirs, image, monkeypatch: pytest.MonkeyPatch) -> None:
    """The fp16 casts used on CUDA, exercised on CPU (no GPU here; CPU float16 kernels suffice)."""
    import grounding_service.backends.hf as hf_module

    monkeypatch.setattr(hf_module, "resolve_dtype", lambda device, fp16: torch.float16)
    config = HFBackendConfig(
        detector=str(model_dirs["dino"]),
        clip=str(model_dirs["clip"]),
        device="cpu",
        dino_box_threshold=LOW_THRESHOLD,
    )
    hf = HFBackend(config)
    assert next(hf._loaded().detector.parameters()).dtype == torch.float16
    plus, minus = hf.detect(image, POSITIVE, NEGATIVE)
    assert plus or minus
    similarity = hf.verify(image, [d.box for d in (plus + minus)[:3]], POSITIVE)
    assert similarity.dtype == np.float32 and np.all(np.abs(similarity) <= 1.0)


def test_detector_input_edges_follow_the_config(model_dirs, image) -> None:
    config = HFBackendConfig(
        detector=str(model_dirs["dino"]),
        clip=str(model_dirs["clip"]),
        device="cpu",
        detector_shortest_edge=96,
        detector_longest_edge=200,
    )
    hf = HFBackend(config)
    assert tuple(hf._dino_pixels(hf._loaded(), image)["pixel_values"].shape) == (1, 3, 96, 170)
    default = HFBackend(HFBackendConfig(detector=str(model_dirs["dino"]), clip=str(model_dirs["clip"])))
    assert tuple(default._dino_pixels(default._loaded(), image)["pixel_values"].shape) == (1, 3, 72, 128)
    plus, minus = hf.detect(image, POSITIVE, NEGATIVE)
    assert all(0 <= d.box[2] <= image.shape[1] and 0 <= d.box[3] <= image.shape[0] for d in plus + minus)


def test_concurrent_calls_give_the_sequential_results(backend: HFBackend, image) -> None:
    from concurrent.futures import ThreadPoolExecutor

    prompt_sets = [(["yellow boat"], ["pier"]), (["red buoy", "marker"], ["wave"]), (["green ship"], [])]
    box = [(5.0, 5.0, 60.0, 50.0)]

    def work(index: int):
        positive, negative = prompt_sets[index % len(prompt_sets)]
        plus, minus = backend.detect(image, positive, negative)
        return plus, minus, backend.verify(image, box, positive), backend.embed_text(positive + negative)

    sequential = [work(i) for i in range(len(prompt_sets))]
    backend.text_cache.clear()
    with ThreadPoolExecutor(max_workers=6) as pool:
        concurrent = list(pool.map(work, range(12)))
    for index, (plus, minus, similarity, embedding) in enumerate(concurrent):
        expected = sequential[index % len(prompt_sets)]
        assert [(d.phrase, d.extras["query"]) for d in plus] == [
            (d.phrase, d.extras["query"]) for d in expected[0]
        ]
        np.testing.assert_allclose(
            np.array([d.box for d in minus]).reshape(-1, 4),
            np.array([d.box for d in expected[1]]).reshape(-1, 4),
            atol=1e-4,
        )
        np.testing.assert_allclose(similarity, expected[2], atol=1e-5)
        np.testing.assert_allclose(embedding, expected[3], atol=1e-5)


def test_owlv2_runs_every_phrase_in_one_pass(model_dirs) -> None:
    config = HFBackendConfig(
        detector=str(model_dirs["owl"]), detector_kind="owlv2", clip=str(model_dirs["clip"]), device="cpu"
    )
    many = [f"marker {c}" for c in "abcdefghijklmnopqrst"]
    assert HFBackend(config).caption_chunks(many, ["pier"]) == [[*many, "pier"]]
