"""The embedded CPU grounding backend: pixel proposals + a small crop classifier.

Nothing here reads scene data: ``detect`` and ``verify`` see only the frame's pixels and the
prompt words. One ``detect`` call segments the frame once (:mod:`.proposals`), classifies every
proposal crop once (:mod:`.model`), and scores each crop against every phrase of P+ and P-
together (:func:`.concept.match_scores`); each box goes to its single best phrase.
"""

from __future__ import annotations

import threading
import zlib
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from grounding_service.backends.base import Detection
from grounding_service.lite import concept
from grounding_service.lite.config import LiteConfig
from grounding_service.lite.crops import (
    CROP_CHANNELS,
    CROP_SIZE,
    CropOutputs,
    apply_deltas_rows,
    extract_crops,
)
from grounding_service.lite.proposals import propose, reduce_frame
from grounding_service.vocabulary import PARENT_CATEGORIES
from services.errors import InputError
from services.geometry import Box, area, clip_box_min_size, iou_matrix, paired_iou

if TYPE_CHECKING:
    from grounding_service.config import GroundingConfig
    from grounding_service.lite.detector import LoadedDetector
    from grounding_service.lite.model import LoadedModel
#: When assigning a box to one phrase, a phrase that leaves the category at parent level ("boat")
#: or names no colour is multiplied by this per missing attribute, so the most specific true
#: description wins ("yellow patrol boat" over "yellow boat" for a yellow patrol boat).
SPECIFICITY_FACTOR = 0.9
#: Frames whose per-box crop-model outputs are remembered (detect, then verify, of one refresh).
RECENT_FRAMES = 4


class _FrameMemo:
    """Crop-model outputs of one frame's boxes: chunks of outputs and where each box's row is."""

    def __init__(self) -> None:
        self.chunks: list[CropOutputs] = []
        self.rows: dict[tuple[float, ...], tuple[int, int]] = {}

    def add(self, boxes: list[tuple[float, ...]], outputs: CropOutputs) -> None:
        chunk = len(self.chunks)
        self.chunks.append(outputs)
        self.rows.update({box: (chunk, row) for row, box in enumerate(boxes)})

    def gather(self, boxes: list[tuple[float, ...]]) -> CropOutputs:
        where = [self.rows[b] for b in boxes]
        if all(chunk == where[0][0] for chunk, _ in where):
            return self.chunks[where[0][0]].take([row for _, row in where])
        return CropOutputs.stack([self.chunks[chunk].take([row]) for chunk, row in where])


def _frame_key(image: np.ndarray) -> tuple:
    """Identity of a frame for the classification memo: buffer address, layout and a pixel sample.

    The sample (a sparse grid, a few hundred bytes) tells apart different frames that happen to
    reuse one buffer, at microsecond cost instead of hashing every pixel.
    """
    sample = image[:: max(1, image.shape[0] // 16), :: max(1, image.shape[1] // 16)]
    return (image.__array_interface__["data"][0], image.shape, image.strides, zlib.crc32(sample.tobytes()))


def _check_image(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        described = (
            f"{image.dtype} array of shape {image.shape}"
            if isinstance(image, np.ndarray)
            else type(image).__name__
        )
        raise InputError(f"image must be an HxWx3 uint8 RGB array, got {described}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise InputError(f"image has zero size: shape {image.shape}")
    return image


def _nms(
    indices: list[int],
    boxes: list[Box],
    scores: np.ndarray,
    labels: np.ndarray,
    iou: float,
    contain: float,
    whole_margin: float = 0.0,
    whole_height_ratio: float = 1.0,
) -> list[int]:
    """Greedy non-maximum suppression over ``indices`` (best score first).

    A box is dropped when it overlaps a kept box by more than ``iou``, or when it has the same
    label (phrase) as a kept box and one of the two lies mostly (``contain`` of its area) inside
    the other: a looser box around the same object (with its reflection, or a neighbour's edge).
    A wider and larger same-label box that holds a kept box (``contain`` of the kept box's area),
    is at most ``whole_height_ratio`` times as tall and scores within ``whole_margin`` of it is
    kept beside it, unless it clashes with another kept box: the crop model rates a length of a
    hull (its bow half) about as well as the whole vessel, and verification then lets the part
    give way to the whole (:func:`~grounding_service.verification.absorb_fragments`) or keeps the
    part when the whole fails a filter. A box that is also taller is a looser frame of the same
    object, not more of it.
    """
    if not indices:
        return []
    order = sorted(indices, key=lambda k: -scores[k])
    ordered = np.asarray([boxes[k] for k in order], np.float64)
    overlaps = iou_matrix(ordered, ordered)
    areas = area(ordered)
    inter = overlaps * (areas[:, None] + areas[None, :]) / (1.0 + overlaps)
    inside = inter / np.maximum(np.minimum(areas[:, None], areas[None, :]), 1e-9)
    same = labels[order][:, None] == labels[order][None, :]
    clash = (overlaps > iou) | (same & (inside >= contain))
    ranked_scores = np.asarray(scores, np.float64)[order]
    widths, heights = ordered[:, 2] - ordered[:, 0], ordered[:, 3] - ordered[:, 1]

    def more_of(rank: int, part: int) -> bool:
        return bool(
            whole_margin > 0.0
            and same[rank, part]
            and widths[rank] > widths[part]
            and areas[rank] > areas[part]  # so ``inside`` is the share of the part's area
            and heights[rank] <= whole_height_ratio * heights[part]
            and inside[rank, part] >= contain
            and ranked_scores[rank] >= ranked_scores[part] - whole_margin
        )

    kept: list[int] = []
    for rank in range(len(order)):
        hits = [q for q in kept if clash[rank, q]]
        if not hits or (len(hits) == 1 and more_of(rank, hits[0])):
            kept.append(rank)
    return [order[rank] for rank in kept]


def first_boxes(
    image: np.ndarray, settings: LiteConfig, detector: LoadedDetector | None
) -> tuple[list[Box], list[str], float]:
    """A frame's boxes before the crop model: colour and contrast proposals, then the detector's
    boxes that no proposal already frames (IoU below ``detector.dedupe_iou``).

    Returns:
        ``(boxes, sources, horizon_y)``: pixels, where each box came from, the horizon row.
    """
    small = reduce_frame(image, settings.proposals)
    result = propose(image, settings.proposals, small)
    boxes = [p.box for p in result.proposals]
    sources = [p.source for p in result.proposals]
    if detector is not None:
        found = [
            box
            for box, _ in detector.boxes(
                image, settings.detector.min_score, settings.detector.max_boxes, reduced=small
            )
        ]
        if found and boxes:
            # Colour regions and detector boxes around the same object: keep the first.
            overlap = iou_matrix(np.asarray(found, np.float64), np.asarray(boxes, np.float64)).max(axis=1)
            found = [
                box for box, best in zip(found, overlap, strict=True) if best < settings.detector.dedupe_iou
            ]
        boxes += found
        sources += ["detector"] * len(found)
    return boxes, sources, result.horizon_y


def _load_crop_model(path: Path) -> LoadedModel:
    # torch and the network code load with the first frame, not when the backend module is imported.
    from grounding_service.lite.model import load_model

    return load_model(path)


def _load_detector(path: Path) -> LoadedDetector:
    from grounding_service.lite.detector import load_detector

    return load_detector(path)


class LiteBackend:
    """Embedded detector, verifier and text encoder; CPU only, no download.

    Args:
        config: The pipeline's config; its ``lite`` section is used. Defaults if None.
        lite: Overrides ``config.lite`` (tests, benchmarks).

    Note:
        Loading the model sets torch's intra-op threads to ``lite.num_threads`` (process-wide),
        because a few 32x32 crops run fastest, and least disruptively, on one core.
    """

    name = "lite"
    #: Thresholds calibrated for this backend's similarity scales: a verified crop needs
    #: p(match) > 0.5 (``verify``); ``tau_excl`` is on all-MiniLM-L6-v2 cosines, where pairs of
    #: the lexicon's synonyms of one category reach 0.49 (median) and 0.76 (p90), and pairs of
    #: two categories' synonyms 0.51 (p90) and 0.82 (max): from 0.9 up no pair of two categories
    #: is dropped from P- (the lexicon's own rules already exclude the known synonyms).
    threshold_defaults: dict[str, float] = {"tau_s": 0.0, "tau_excl": 0.9}

    def __init__(self, config: GroundingConfig | None = None, lite: LiteConfig | None = None):
        self.settings: LiteConfig = lite or (config.lite if config is not None else LiteConfig())
        self._model: LoadedModel | None = None
        self._detector: LoadedDetector | None = None
        self._lock = threading.Lock()
        self._recent: dict[tuple, _FrameMemo] = {}

    # ------------------------------------------------------------------ model
    @property
    def model(self) -> LoadedModel:
        """The crop model, loaded on first use."""
        return self._load_once("_model", _load_crop_model, self.settings.weights)

    @property
    def detector(self) -> LoadedDetector | None:
        """The instance detector when ``lite.detector.enabled`` (loaded on first use), else None."""
        if not self.settings.detector.enabled:
            return None
        return self._load_once("_detector", _load_detector, self.settings.detector.weights)

    def _load_once(self, attribute: str, load: Callable[[Path], Any], path: Path) -> Any:
        """``load(path)``'s result, kept in ``attribute``: loaded once even when threads race to it.
        Every frame reads the networks through here, so the loaded case is one attribute read."""
        value = getattr(self, attribute)
        if value is None:
            with self._lock:
                value = getattr(self, attribute)
                if value is None:
                    import torch

                    torch.set_num_threads(self.settings.num_threads)
                    value = load(path)
                    setattr(self, attribute, value)
        return value

    def warmup(self) -> None:
        """Load the weights, run one pass over a synthetic frame, and run the crop model once at
        every batch size a refresh can give it.

        The convolution library builds (and caches) its kernels per input shape, which costs a
        few times a whole forward pass: without this the first frame with each new crop count
        pays that (a spike of several milliseconds) instead of the start-up.
        """
        frame = np.zeros((96, 128, 3), np.uint8)
        frame[48:, :] = (30, 60, 90)
        frame[40:60, 60:70] = (230, 20, 200)
        self.detect(frame, ["magenta floating marker"], ["red floating marker"])
        detector_boxes = self.settings.detector.max_boxes if self.settings.detector.enabled else 0
        largest = max(self.settings.proposals.max_proposals + detector_boxes, self.settings.refine_max_boxes)
        for count in range(1, largest + 1):
            self.model.predict(np.zeros((count, CROP_SIZE, CROP_SIZE, CROP_CHANNELS), np.uint8))

    def classify(self, image: np.ndarray, boxes: list[Box]) -> CropOutputs:
        """Crop-model outputs for boxes (pixels).

        Outputs of the most recent frames are remembered per box, so ``verify`` after ``detect`` on
        the same frame does not run the model again for boxes ``detect`` already classified.
        """

        image = _check_image(image)
        key = _frame_key(image)
        wanted = [tuple(float(v) for v in b) for b in boxes]
        with self._lock:
            memo = self._recent.get(key)
        missing = list(dict.fromkeys(b for b in wanted if memo is None or b not in memo.rows))
        if missing:
            outputs = self.model.predict(extract_crops(image, missing, self.settings.crop_context))
            with self._lock:
                memo = self._recent.pop(key, None) or _FrameMemo()
                memo.add(missing, outputs)
                self._recent[key] = memo
                while len(self._recent) > RECENT_FRAMES:
                    self._recent.pop(next(iter(self._recent)))
        if not wanted:
            return CropOutputs.empty(len(self.model.categories), len(self.model.colours))
        return memo.gather(wanted)

    def candidates(self, image: np.ndarray) -> tuple[list[Box], list[str], CropOutputs, float]:
        """Every scored box of a frame: proposals, then the model's refinements of the object-like ones.

        Returns:
            ``(boxes, sources, outputs, horizon_y)``: pixels, where each box came from, the crop
            model's outputs for each box, and the proposal stage's horizon row.
        """

        image = _check_image(image)
        boxes, sources, horizon_y = first_boxes(image, self.settings, self.detector)
        if not boxes:
            return (
                [],
                [],
                CropOutputs.empty(len(self.model.categories), len(self.model.colours)),
                horizon_y,
            )
        height, width = image.shape[:2]
        all_boxes, all_sources = list(boxes), list(sources)
        rounds = [self.classify(image, boxes)]
        latest = list(range(len(boxes)))  # indices (into all_boxes) of the last round's boxes
        for _ in range(self.settings.refine_rounds):
            # Refine object-like boxes the model thinks are badly framed; drop refinements that
            # barely move (the earlier outputs already stand for them).
            outputs = rounds[-1]
            wanted = (1.0 - outputs.p_category[:, -1] >= self.settings.refine_min_object) & (
                outputs.iou < self.settings.refine_max_iou
            )
            rows = np.flatnonzero(wanted)
            # At most refine_max_boxes of them (the budget of a refresh), the most object-like first.
            rows = rows[np.argsort(outputs.p_category[rows, -1], kind="stable")][
                : self.settings.refine_max_boxes
            ]
            origins = np.asarray([all_boxes[latest[row]] for row in rows], np.float64).reshape(-1, 4)
            regressed = apply_deltas_rows(origins, outputs.deltas[rows], self.settings.crop_context)
            moved = [clip_box_min_size(box, width, height) for box in regressed.tolist()]
            still = paired_iou(origins, np.asarray(moved, np.float64).reshape(-1, 4))
            keep = np.flatnonzero(still < self.settings.refine_same_iou).tolist()
            refined = [moved[k] for k in keep]
            refined_from = [latest[rows[k]] for k in keep]
            if not refined:
                break
            latest = list(range(len(all_boxes), len(all_boxes) + len(refined)))
            all_boxes += refined
            all_sources += [f"{all_sources[k]}+refined" for k in refined_from]
            rounds.append(self.classify(image, refined))
        return all_boxes, all_sources, CropOutputs.stack(rounds), horizon_y

    # ------------------------------------------------------------------ protocol
    def detect(
        self, image: np.ndarray, positive: list[str], negative: list[str]
    ) -> tuple[list[Detection], list[Detection]]:
        """One pass over P+ and P- together.

        Args:
            image: HxWx3 uint8 RGB frame.
            positive: target prompts P+.
            negative: distractor prompts P-.

        Returns:
            ``(B+, B-)``: boxes in pixels, each assigned to its single best phrase (ties go to P+),
            score = p(phrase matches crop) x predicted localisation IoU, at least ``min_score``,
            overlapping duplicates suppressed across all phrases (greedy NMS, best score kept).
        """
        image = _check_image(image)
        phrases = list(positive) + list(negative)
        if not phrases:
            return [], []
        boxes, sources, outputs, horizon_y = self.candidates(image)
        if not boxes:
            return [], []
        match = concept.match_scores(
            outputs.p_category, outputs.p_colour, phrases, self.settings.unknown_category_weight
        )
        scores = match * outputs.iou[:, None]
        best = (scores * self._specificity(tuple(phrases))[None, :]).argmax(axis=1)  # first max: P+ wins ties
        best_score = scores[np.arange(len(boxes)), best]
        # One box per object: duplicates (a seed and its refinement) are suppressed whatever
        # phrase they went to, so B- never holds a second copy of a B+ object.
        confident = [i for i in range(len(boxes)) if best_score[i] >= self.settings.min_score]
        positives: list[Detection] = []
        negatives: list[Detection] = []
        categories, colours = self.model.categories, self.model.colours
        kept = _nms(
            confident,
            boxes,
            best_score,
            best,
            self.settings.nms_iou,
            self.settings.nms_contain,
            self.settings.nms_whole_margin,
            self.settings.nms_whole_height_ratio,
        )
        for i in kept:
            j = int(best[i])
            detection = Detection(
                box=tuple(float(v) for v in boxes[i]),
                score=float(best_score[i]),
                phrase=phrases[j],
                negative=j >= len(positive),
                extras={
                    "category": categories[int(outputs.p_category[i].argmax())],
                    "colour": colours[int(outputs.p_colour[i].argmax())],
                    "match": float(match[i, j]),
                    "iou": float(outputs.iou[i]),
                    "source": sources[i],
                    "horizon_y": horizon_y,
                },
            )
            (negatives if detection.negative else positives).append(detection)
        positives.sort(key=lambda d: -d.score)
        negatives.sort(key=lambda d: -d.score)
        return positives, negatives

    def verify(self, image: np.ndarray, boxes: list[Box], prompts: list[str]) -> np.ndarray:
        """Agreement of each box crop with each prompt, (len(boxes), len(prompts)) in [-1, 1].

        The value is ``2 p - 1`` where ``p`` is the crop model's probability that the crop shows
        what the prompt names (category or parent, and colour), times SPECIFICITY_FACTOR per
        attribute the prompt leaves open (a generic "magenta object" describes a magenta ball less
        well than "magenta floating marker" does): a calibrated stand-in for CLIP's cosine, so 0
        means "as likely as not".
        """
        image = _check_image(image)
        if not boxes or not prompts:
            return np.zeros((len(boxes), len(prompts)), np.float32)
        outputs = self.classify(image, list(boxes))
        match = concept.match_scores(
            outputs.p_category, outputs.p_colour, list(prompts), self.settings.unknown_category_weight
        )
        match = match * self._specificity(tuple(prompts))[None, :]
        return (2.0 * match - 1.0).astype(np.float32)

    def embed_text(self, texts: list[str]) -> np.ndarray:
        """Sentence embeddings of texts (all-MiniLM-L6-v2, :mod:`grounding_service.text_encoder`),
        (len(texts), 384), L2-normalised: the P- exclusion rule compares them by cosine, as the
        paper's text encoder would, instead of looking the words up in the concept tables."""
        from grounding_service import text_encoder

        return text_encoder.encode(list(texts))

    # ------------------------------------------------------------------ helpers
    @staticmethod
    @lru_cache(maxsize=512)
    def _specificity(phrases: tuple[str, ...]) -> np.ndarray:
        factors = np.ones(len(phrases), np.float32)
        for j, phrase in enumerate(phrases):
            spec = concept.spec_of(phrase)
            missing = int(spec.category in PARENT_CATEGORIES or spec.category is None) + int(
                spec.colour is None
            )
            factors[j] = SPECIFICITY_FACTOR**missing
        factors.setflags(write=False)  # shared through the cache
        return factors
