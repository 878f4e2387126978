"""The lite backend's shared concept space for text and crops, and phrase-to-crop match scores.

A concept vector has one block per kind of meaning:

    [ categories (9) | parents (2) | colours (9) | sizes (2) | background (1) | other nouns (8) ]

A phrase is encoded from its parse (:func:`grounding_service.parse.parse_phrase`): one-hot
category (a parent spreads over its children), parent, colour and size; a noun outside the scene
vocabulary ("pier") lands in a hashed "other" slot, so it is similar to nothing in the scene. A
crop is encoded from the crop model's probabilities in the same blocks (its colour block scaled
by how likely it is an object at all, its background mass in the background slot). Cosine
similarity in this space is what ``embed_text`` and ``verify`` expose.

Typical cosines (block weights below): a phrase vs itself 1; "buoy" vs "green buoy" 0.77;
"yellow patrol boat" vs "red patrol boat" or "yellow tugboat" 0.60; a confident crop of the right
object vs its full description ~1, vs a description differing in colour or category ~0.6.
"""

from __future__ import annotations

import zlib
from functools import lru_cache

import numpy as np

from grounding_service import vocabulary as V
from grounding_service.parse import TargetSpec, parse_phrase

#: Block weights: category identity dominates, then colour; size is a light hint.
CATEGORY_WEIGHT = 1.0
PARENT_WEIGHT = 0.7
COLOUR_WEIGHT = 1.0
SIZE_WEIGHT = 0.5
BACKGROUND_WEIGHT = 1.0
#: Hashed slots for nouns outside the scene vocabulary.
OTHER_SLOTS = 8
SIZES: tuple[str, ...] = ("large", "small")

_N_CAT, _N_PAR, _N_COL = len(V.CATEGORIES), len(V.PARENT_CATEGORIES), len(V.COLOUR_CLASSES)
_CAT0 = 0
_PAR0 = _CAT0 + _N_CAT
_COL0 = _PAR0 + _N_PAR
_SIZE0 = _COL0 + _N_COL
_BG = _SIZE0 + len(SIZES)
_OTHER0 = _BG + 1
#: Length of every concept vector.
CONCEPT_DIM = _OTHER0 + OTHER_SLOTS

#: (n_categories, n_parents) 0/1 matrix: which scene category belongs to which parent.
PARENT_MATRIX = np.array(
    [[1.0 if V.PARENTS[c] == p else 0.0 for p in V.PARENT_CATEGORIES] for c in V.CATEGORIES], np.float32
)


@lru_cache(maxsize=4096)
def spec_of(text: str) -> TargetSpec:
    """Parse of a prompt phrase, cached (prompt sets repeat every frame)."""
    return parse_phrase(text)


def _other_slot(word: str) -> int:
    return _OTHER0 + zlib.crc32(word.encode("utf-8")) % OTHER_SLOTS


@lru_cache(maxsize=4096)
def _text_vector(text: str) -> np.ndarray:
    spec = spec_of(text)
    vector = np.zeros(CONCEPT_DIM, np.float32)
    if spec.category in V.CATEGORIES:
        vector[_CAT0 + V.CATEGORIES.index(spec.category)] = CATEGORY_WEIGHT
    elif spec.category in V.PARENT_CATEGORIES:
        members = [V.CATEGORIES.index(c) for c in V.children(spec.category)]
        vector[[_CAT0 + m for m in members]] = CATEGORY_WEIGHT / np.sqrt(len(members))
    parent = spec.parent or (spec.category if spec.category in V.PARENT_CATEGORIES else None)
    if parent is not None:
        vector[_PAR0 + V.PARENT_CATEGORIES.index(parent)] = PARENT_WEIGHT
    if spec.colour is not None:
        vector[_COL0 + V.COLOUR_CLASSES.index(spec.colour)] = COLOUR_WEIGHT
    if spec.size is not None:
        vector[_SIZE0 + SIZES.index(spec.size)] = SIZE_WEIGHT
    if spec.noun is not None and spec.category is None:
        vector[_other_slot(spec.noun)] = CATEGORY_WEIGHT
    if not vector.any():  # nothing known ("", "the object"): a slot of its own wording
        vector[_other_slot(" ".join(text.lower().split()))] = CATEGORY_WEIGHT
    vector /= np.linalg.norm(vector)
    vector.setflags(write=False)
    return vector


def text_vectors(texts: list[str]) -> np.ndarray:
    """L2-normalised concept vectors of phrases, (len(texts), CONCEPT_DIM) float32."""
    if not texts:
        return np.zeros((0, CONCEPT_DIM), np.float32)
    return np.stack([_text_vector(t) for t in texts])


def crop_vectors(p_category: np.ndarray, p_colour: np.ndarray) -> np.ndarray:
    """L2-normalised concept vectors of crops from the crop model's probabilities.

    Args:
        p_category: (N, n_categories + 1) probabilities; the last column is background.
        p_colour: (N, n_colours) probabilities.

    Returns:
        (N, CONCEPT_DIM) float32.
    """
    n = len(p_category)
    vectors = np.zeros((n, CONCEPT_DIM), np.float32)
    objects = p_category[:, :_N_CAT]
    p_object = objects.sum(axis=1, keepdims=True)
    vectors[:, _CAT0 : _CAT0 + _N_CAT] = CATEGORY_WEIGHT * objects
    vectors[:, _PAR0 : _PAR0 + _N_PAR] = PARENT_WEIGHT * objects @ PARENT_MATRIX
    vectors[:, _COL0 : _COL0 + _N_COL] = COLOUR_WEIGHT * p_object * p_colour
    vectors[:, _BG] = BACKGROUND_WEIGHT * p_category[:, _N_CAT]
    return vectors / np.maximum(np.linalg.norm(vectors, axis=1, keepdims=True), 1e-12)


@lru_cache(maxsize=512)
def phrase_matrices(phrases: tuple[str, ...], unknown_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-phrase selectors, cached per prompt set: ``(category (C + 1, P), colour (K + 1, P))``.

    ``p_category @ category`` is each phrase's p(category match); ``[p_colour, 1] @ colour`` its
    p(colour match) (the constant column serves phrases naming no colour).
    """
    category = np.zeros((_N_CAT + 1, len(phrases)), np.float32)
    colour = np.zeros((_N_COL + 1, len(phrases)), np.float32)
    for j, phrase in enumerate(phrases):
        spec = spec_of(phrase)
        if spec.category in V.CATEGORIES:
            category[V.CATEGORIES.index(spec.category), j] = 1.0
        elif spec.category in V.PARENT_CATEGORIES:
            category[:_N_CAT, j] = PARENT_MATRIX[:, V.PARENT_CATEGORIES.index(spec.category)]
        elif spec.noun is not None:
            pass  # a noun the crop model has no class for: never matches
        elif spec.colour is not None or spec.size is not None:
            category[:_N_CAT, j] = 1.0
        else:
            category[:_N_CAT, j] = unknown_weight
        colour[V.COLOUR_CLASSES.index(spec.colour) if spec.colour is not None else _N_COL, j] = 1.0
    category.setflags(write=False)
    colour.setflags(write=False)
    return category, colour


def match_scores(
    p_category: np.ndarray, p_colour: np.ndarray, phrases: list[str], unknown_weight: float
) -> np.ndarray:
    """Probability that each crop shows what each phrase names: p(category match) x p(colour match).

    A parent phrase ("boat") sums its children; a phrase without a category but with a colour or a
    generic noun ("the orange one") takes p(any object); a phrase naming nothing known takes
    ``unknown_weight`` x p(any object); a noun outside the scene vocabulary ("pier") scores 0, since
    the crop model knows no such class. Size words are not scored here (they are relative: the
    pipeline resolves them among candidates).

    Args:
        p_category: (N, n_categories + 1) probabilities, background last.
        p_colour: (N, n_colours) probabilities.
        phrases: prompt phrases.
        unknown_weight: factor for phrases naming nothing the vocabulary knows.

    Returns:
        (N, len(phrases)) float32 in [0, 1].
    """
    category, colour = phrase_matrices(tuple(phrases), float(unknown_weight))
    with_one = np.concatenate([p_colour, np.ones((len(p_colour), 1), p_colour.dtype)], axis=1)
    return ((p_category @ category) * (with_one @ colour)).astype(np.float32)
