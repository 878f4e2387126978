"""Phrase bookkeeping and box decoding for the ``hf`` detectors.

GroundingDINO reads one caption of dot-terminated phrases ("yellow patrol boat. pier.") and scores
every query box against every caption token. We build the token ids ourselves, phrase by phrase,
so each phrase's token span is known exactly; each box then goes to the one phrase whose span holds
its highest token logit (the processor's ``text_labels`` instead merge every token above a
threshold, giving labels such as "red buoy green buoy").
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.geometry import Box, iou_matrix

#: Characters GroundingDINO treats as phrase delimiters; inside a phrase they would split it.
_DELIMITERS = re.compile(r"[.?]")
_SPACES = re.compile(r"\s+")


@dataclass(frozen=True)
class Phrase:
    """One prompt phrase as the detector sees it."""

    text: str  #: normalised: lowercase, no delimiters, single spaces
    original: str  #: as given in P+ or P- (what ``Detection.phrase`` reports)
    negative: bool  #: True when it came from P-


@dataclass(frozen=True)
class RawBox:
    """One decoded detector box before suppression, in input-image pixels."""

    box: Box
    score: float
    phrase: int  #: index into the phrase list
    chunk: int
    query: int


def normalize_phrase(text: str) -> str:
    """Lowercase, drop phrase delimiters ('.', '?') and collapse whitespace."""
    return _SPACES.sub(" ", _DELIMITERS.sub(" ", text.lower())).strip()


def build_phrases(positive: list[str], negative: list[str]) -> list[Phrase]:
    """P+ then P-, normalised and deduplicated (a phrase in both sets counts as positive)."""
    phrases: list[Phrase] = []
    seen: set[str] = set()
    for negative_flag, prompts in ((False, positive), (True, negative)):
        for prompt in prompts:
            text = normalize_phrase(prompt)
            if text and text not in seen:
                seen.add(text)
                phrases.append(Phrase(text=text, original=prompt, negative=negative_flag))
    return phrases


def phrase_token_ids(tokenizer: Any, phrases: list[Phrase], budget: int) -> list[list[int]]:
    """Token ids of each phrase without special tokens, each cut to fit ``budget`` with its dot.

    A phrase too long for one pass (a 2000-character description) keeps its longest word prefix
    that fits: the caption is never cut silently mid-phrase by the model's own limit.
    """
    texts = [phrase.text for phrase in phrases]
    ids = tokenizer(texts, add_special_tokens=False)["input_ids"] if texts else []
    fitted: list[list[int]] = []
    for text, tokens in zip(texts, ids, strict=True):
        if len(tokens) + 1 > budget:
            # Word pieces never cross spaces, so per-word tokens concatenate to the phrase's tokens.
            per_word = tokenizer(text.split(" "), add_special_tokens=False)["input_ids"]
            tokens = []
            for word in per_word:
                if len(tokens) + len(word) + 1 > budget:
                    break
                tokens.extend(word)
            tokens = tokens or per_word[0][: budget - 1]
        fitted.append(list(tokens))
    return fitted


def chunk_phrases(token_ids: list[list[int]], budget: int) -> list[list[int]]:
    """Greedy split of phrase indices into chunks of at most ``budget`` tokens.

    Args:
        token_ids: Per phrase, its tokens (each costs ``len + 1``: the phrase and its dot).
        budget: Tokens per chunk, not counting the chunk's [CLS] and [SEP].
    """
    chunks: list[list[int]] = []
    used = budget + 1
    for index, tokens in enumerate(token_ids):
        cost = len(tokens) + 1
        if used + cost > budget:
            chunks.append([])
            used = 0
        chunks[-1].append(index)
        used += cost
    return chunks


def build_caption_batch(
    chunks: list[list[int]], token_ids: list[list[int]], tokenizer: Any
) -> tuple[dict[str, Any], list[list[tuple[int, int]]]]:
    """GroundingDINO text inputs for every chunk, padded to the longest, and each phrase's token span.

    Returns:
        The ``input_ids``/``attention_mask``/``token_type_ids`` tensors (n_chunks, L) and, per chunk,
        the ``[start, end)`` token positions of its phrases, in chunk order.
    """
    import torch

    dot = tokenizer.convert_tokens_to_ids(".")
    rows: list[list[int]] = []
    spans: list[list[tuple[int, int]]] = []
    for chunk in chunks:
        row = [tokenizer.cls_token_id]
        chunk_spans = []
        for index in chunk:
            start = len(row)
            row.extend(token_ids[index])
            chunk_spans.append((start, len(row)))
            row.append(dot)
        row.append(tokenizer.sep_token_id)
        rows.append(row)
        spans.append(chunk_spans)
    length = max(len(row) for row in rows)
    input_ids = torch.full((len(rows), length), tokenizer.pad_token_id, dtype=torch.long)
    attention = torch.zeros((len(rows), length), dtype=torch.long)
    for i, row in enumerate(rows):
        input_ids[i, : len(row)] = torch.tensor(row, dtype=torch.long)
        attention[i, : len(row)] = 1
    text = {
        "input_ids": input_ids,
        "attention_mask": attention,
        "token_type_ids": torch.zeros_like(input_ids),
    }
    return text, spans


def _to_pixels(cxcywh: np.ndarray, scale: tuple[float, float], size: tuple[int, int]) -> np.ndarray:
    """Normalised (cx, cy, w, h) -> clipped (x1, y1, x2, y2) pixels; ``scale`` = (sx, sy)."""
    width, height = size
    cx, cy, w, h = cxcywh.T
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    boxes *= np.array([scale[0], scale[1], scale[0], scale[1]])
    np.clip(boxes, 0.0, np.array([width, height, width, height], dtype=np.float64), out=boxes)
    return boxes


def decode_grounding_dino(
    logits: Any,
    pred_boxes: Any,
    chunks: list[list[int]],
    spans: list[list[tuple[int, int]]],
    image_size: tuple[int, int],
    threshold: float,
) -> list[RawBox]:
    """Boxes whose best phrase scores at least ``threshold``, each assigned to that phrase.

    Args:
        logits: (n_chunks, n_queries, max_text_len) token logits.
        pred_boxes: (n_chunks, n_queries, 4) normalised (cx, cy, w, h) relative to the image.
        chunks: Phrase indices of each chunk.
        spans: Token spans of each chunk's phrases (``build_caption_batch``).
        image_size: (width, height) of the input image, pixels.
        threshold: Minimum sigmoid probability of the assigned phrase's best token.
    """
    import torch

    found: list[RawBox] = []
    width, height = image_size
    for c, (chunk, chunk_spans) in enumerate(zip(chunks, spans, strict=True)):
        probs = torch.sigmoid(logits[c].float())  # (Q, T)
        mask = torch.zeros((len(chunk_spans), probs.shape[-1]), dtype=torch.bool, device=probs.device)
        for k, (start, end) in enumerate(chunk_spans):
            mask[k, start:end] = True
        # Best token of each phrase span, per query: (Q, K).
        span_scores = torch.where(mask[None], probs[:, None, :], torch.zeros(())).amax(dim=-1)
        scores, best = span_scores.max(dim=-1)
        keep = torch.nonzero(scores >= threshold).flatten()
        if keep.numel() == 0:
            continue
        boxes = _to_pixels(
            pred_boxes[c, keep].float().cpu().numpy().astype(np.float64), (width, height), image_size
        )
        for row, query in enumerate(keep.tolist()):
            found.append(
                RawBox(
                    tuple(float(v) for v in boxes[row]),
                    float(scores[query]),
                    chunk[int(best[query])],
                    c,
                    query,
                )
            )
    return found


def decode_owlv2(logits: Any, pred_boxes: Any, image_size: tuple[int, int], threshold: float) -> list[RawBox]:
    """OWLv2 boxes whose best query scores at least ``threshold``; queries are the phrases in order.

    OWLv2 pads the frame to a square before resizing, so normalised boxes scale by the longer side.
    """
    import torch

    probs = torch.sigmoid(logits[0].float())  # (patches, n_queries)
    scores, best = probs.max(dim=-1)
    keep = torch.nonzero(scores >= threshold).flatten()
    if keep.numel() == 0:
        return []
    side = float(max(image_size))
    boxes = _to_pixels(pred_boxes[0, keep].float().cpu().numpy().astype(np.float64), (side, side), image_size)
    return [
        RawBox(tuple(float(v) for v in boxes[row]), float(scores[query]), int(best[query]), 0, query)
        for row, query in enumerate(keep.tolist())
    ]


def suppress(raw: list[RawBox], iou_threshold: float, max_boxes: int, min_side: float) -> list[RawBox]:
    """Per-phrase greedy NMS, then the ``max_boxes`` best overall.

    Boxes with a side under ``min_side`` pixels (or no area) are dropped first.

    Boxes of different phrases never suppress each other: a target box overlapping a distractor box
    is exactly what the distractor-conflict filter downstream must see.
    """
    raw = [r for r in raw if min(r.box[2] - r.box[0], r.box[3] - r.box[1]) >= max(min_side, 1e-9)]
    raw.sort(key=lambda r: -r.score)
    kept: list[RawBox] = []
    if iou_threshold >= 1.0:
        return raw[:max_boxes]
    by_phrase: dict[int, list[np.ndarray]] = {}
    for candidate in raw:
        box = np.asarray(candidate.box)
        previous = by_phrase.setdefault(candidate.phrase, [])
        if previous and float(iou_matrix(box[None], np.stack(previous)).max()) > iou_threshold:
            continue
        previous.append(box)
        kept.append(candidate)
        if len(kept) == max_boxes:
            break
    return kept
