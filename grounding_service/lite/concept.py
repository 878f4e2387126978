"""The lite backend's phrase-to-crop match scores: how likely a crop shows what a phrase names.

A phrase is read through its parse (:func:`grounding_service.parse.parse_phrase`): its category (a
parent spreads over its children) and colour select columns of the crop model's probabilities, so
a score is p(category match) x p(colour match). Text-to-text similarity (the P- exclusion rule) is
the sentence encoder's (``LiteBackend.embed_text``), not this module's.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from grounding_service import vocabulary as V
from grounding_service.parse import TargetSpec, parse_phrase

_N_CAT, _N_COL = len(V.CATEGORIES), len(V.COLOUR_CLASSES)

#: (n_categories, n_parents) 0/1 matrix: which scene category belongs to which parent.
PARENT_MATRIX = np.array(
    [[1.0 if V.PARENTS[c] == p else 0.0 for p in V.PARENT_CATEGORIES] for c in V.CATEGORIES], np.float32
)


@lru_cache(maxsize=4096)
def spec_of(text: str) -> TargetSpec:
    """Parse of a prompt phrase, cached (prompt sets repeat every frame)."""
    return parse_phrase(text)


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
