"""Maritime prompt construction (paper section 3.2.1, Table 1): P+(g) and P-(g) from a description.

P+ holds the description's own core wording plus template expressions of the same target (category
and parent forms, colour + category, "floating <colour> object", ...). P- starts from the harbour
distractor vocabulary plus every scene category in other colours, and drops target-compatible terms:

* lexical rules (synonym and parent category): a term whose category equals the target's, is its
  parent or its child, with no contradicting colour, is compatible;
* text-embedding similarity: a term the lexicon cannot tell apart from the target (no contradicting
  colour or category) is dropped when its cosine with the description reaches ``tau_excl``. Terms the
  lexicon proves incompatible ("red floating marker" for a magenta one) are kept, because sentence
  embeddings barely separate colours.

The instruction's own negated objects are always added (except a size-only contrast such as "instead
of the small one", which the size rule of verification resolves). Verification maximises over the
target-equivalent part of P+ only (``PromptSet.verification``), see :func:`equivalent_prompts`.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from grounding_service import vocabulary as V
from grounding_service.backends.base import GroundingBackend
from grounding_service.parse import TargetSpec, parse_phrase

#: The string-embedding cache holds this many strings per cached description.
_TEXT_CACHE_FACTOR = 64
#: Target-expression templates per category. ``{c}`` is the colour word ("" when none is given).
TEMPLATES: dict[str, tuple[str, ...]] = {
    "floating_marker": ("{c} floating marker", "{c} floating ball", "floating {c} object", "{c} ball marker"),
    "buoy": ("{c} buoy", "{c} navigation buoy", "{c} navigation marker"),
    "cylinder_marker": ("{c} cylinder marker", "{c} cylindrical marker", "{c} cylinder"),
    "safe_water_mark": ("safe water mark", "red and white striped buoy", "{c} safe water buoy"),
    "patrol_boat": ("{c} patrol boat", "{c} boat", "{c} patrol vessel"),
    "tugboat": ("{c} tugboat", "{c} tug", "{c} tug boat"),
    "container_ship": ("{c} container ship", "{c} container vessel", "{c} cargo ship with containers"),
    "cargo_ship": ("{c} cargo ship", "{c} freighter", "{c} cargo vessel"),
    "tanker": ("{c} tanker", "{c} oil tanker", "{c} tanker ship"),
    "vessel": ("{c} vessel", "{c} boat", "{c} ship"),
    "marker": ("{c} marker", "floating {c} object", "{c} buoy"),
    "unknown": ("{c} object", "floating {c} object"),
}


@dataclass(frozen=True)
class PromptSet:
    """The prompt sets of one description.

    Attributes:
        spec: The parsed description.
        positive: P+(g), original wording first.
        negative: P-(g); empty means the distractor-conflict term is skipped.
        verify: The prompts of P+ that name the target's own category (the original wording and
            its equivalents, not generalisations such as "yellow boat" for a patrol boat).
        excluded: ``(term, reason)`` for each vocabulary term dropped from P-: reason is "synonym"
            (same category), "parent" (parent/child category) or "embedding" (cosine >= tau_excl).
    """

    spec: TargetSpec
    positive: tuple[str, ...]
    negative: tuple[str, ...]
    excluded: tuple[tuple[str, str], ...] = ()
    verify: tuple[str, ...] = ()

    @property
    def verification(self) -> tuple[str, ...]:
        """The prompts s_i maximises over: the target-equivalent part of P+ (all of P+ if none)."""
        return self.verify or self.positive


def _clean(text: str) -> str:
    return " ".join(text.split())


def positive_prompts(spec: TargetSpec) -> tuple[str, ...]:
    """P+(g): the core wording, the canonical phrase and the category's templates."""
    if spec.category is None and spec.colour is None:
        # Nothing the vocabulary knows; an open-vocabulary detector may still know the noun.
        return (spec.head,) if spec.noun else ()
    colour = spec.colour or ""
    out: list[str] = [spec.head, spec.canonical() if spec.size else ""]
    out.append(_clean(f"{colour} {V.CATEGORY_NOUNS.get(spec.category or '', spec.noun or 'object')}"))
    if spec.noun is None:
        for template in TEMPLATES[spec.category or "unknown"]:
            phrase = _clean(template.format(c=colour))
            parsed = parse_phrase(phrase)
            # A template must keep the colour the description names: a colourless one ("safe water
            # mark") or one with a colour of its own ("red and white striped buoy") would let an
            # object of any colour match "the grey safe water buoy".
            if spec.colour is not None and parsed.colour != spec.colour:
                continue
            if colour or spec.category is None or parsed.category == spec.category:
                out.append(phrase)
    return tuple(dict.fromkeys(p for p in (_clean(p) for p in out) if p))


def equivalent_prompts(spec: TargetSpec, positive: tuple[str, ...]) -> tuple[str, ...]:
    """The prompts of P+ that name the target itself: same category (or none named) and colour.

    Generalising templates ("yellow boat" for a yellow patrol boat, "floating magenta object" for a
    magenta floating marker) help detection recall, but in the verifier's max over prompts they
    would let a sibling category (a yellow tugboat, a magenta buoy) match as well as the target.
    """
    out = []
    for i, phrase in enumerate(positive):
        p = parse_phrase(phrase)
        same_category = p.category == spec.category or (i == 0 and p.category is None)
        # A named colour binds every equivalent; without one, a prompt naming no colour is equivalent.
        same_colour = p.colour == spec.colour or (i == 0 and p.colour is None)
        if same_category and same_colour:
            out.append(phrase)
    return tuple(out)


def _candidate_terms(spec: TargetSpec) -> list[str]:
    """The initial distractor set P-_0: harbour vocabulary plus scene categories in other colours."""
    terms = list(V.HARBOUR_DISTRACTORS)
    family = V.PARENTS.get(spec.category or "", spec.category)
    for category in V.CATEGORIES:
        terms.append(V.CATEGORY_NOUNS[category])
        # same colour, other shape of the same family: the semantic/shape distractors
        if spec.colour is not None and V.PARENTS[category] == family:
            terms.append(f"{spec.colour} {V.CATEGORY_NOUNS[category]}")
    if spec.category in V.CATEGORIES or spec.category in V.PARENT_CATEGORIES:
        noun = V.CATEGORY_NOUNS[spec.category]
        terms += [f"{c} {noun}" for c in V.COLOUR_CLASSES if c != spec.colour]
    return list(dict.fromkeys(terms))


def lexical_relation(term: TargetSpec, target: TargetSpec) -> str | None:
    """How a distractor term relates to the target by the vocabulary rules.

    Returns:
        "synonym" (same category, compatible colour), "parent" (one is the other's parent, compatible
        colour), "incompatible" (a contradicting colour or a disjoint category), or None when the
        lexicon cannot tell (the term names no category, or the target has none).
    """
    colour_clash = term.colour is not None and target.colour is not None and term.colour != target.colour
    if colour_clash:
        return "incompatible"
    if term.category is None or (target.category is None and target.noun is None):
        return None
    if target.category is None:
        return "incompatible"  # target is an out-of-vocabulary noun, term is a scene category
    if term.category == target.category:
        # "red buoy" is compatible with "buoy" only when the target names no other colour (checked above)
        return "synonym" if term.colour in (None, target.colour) or target.colour is None else "incompatible"
    related = (
        V.PARENTS.get(term.category) == target.category or V.PARENTS.get(target.category) == term.category
    )
    return "parent" if related else "incompatible"


def _same_object(neg: TargetSpec, target: TargetSpec) -> bool:
    """A negated object that differs from the target only by size ("instead of the small one")."""
    return neg.category == target.category and neg.colour in (None, target.colour) and neg.noun == target.noun


class PromptBuilder:
    """Builds and caches prompt sets; text embeddings come from the backend (cached per string).

    Args:
        backend: Supplies ``embed_text`` for the exclusion rule.
        tau_excl: Cosine threshold of the exclusion rule.
        cache_size: Descriptions (and strings) kept in the LRU caches.
    """

    def __init__(self, backend: GroundingBackend, tau_excl: float, cache_size: int = 256) -> None:
        self.backend = backend
        self.tau_excl = float(tau_excl)
        self.cache_size = int(cache_size)
        self._prompts: OrderedDict[str, PromptSet] = OrderedDict()
        self._text: OrderedDict[str, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def build(self, spec: TargetSpec) -> PromptSet:
        """The prompt sets of a parsed description (cached by its original wording)."""
        with self._lock:
            hit = self._prompts.get(spec.text)
            if hit is not None and hit.spec == spec:
                self._prompts.move_to_end(spec.text)
                return hit
        built = self._build(spec)
        with self._lock:
            self._prompts[spec.text] = built
            while len(self._prompts) > self.cache_size:
                self._prompts.popitem(last=False)
        return built

    def _build(self, spec: TargetSpec) -> PromptSet:
        positive = positive_prompts(spec)
        if not positive:
            return PromptSet(spec=spec, positive=(), negative=())
        keep: list[str] = []
        undecided: list[str] = []
        excluded: list[tuple[str, str]] = []
        for term in _candidate_terms(spec):
            if term in positive:
                excluded.append((term, "synonym"))
                continue
            relation = lexical_relation(parse_phrase(term), spec)
            if relation in ("synonym", "parent"):
                excluded.append((term, relation))
            elif relation == "incompatible":
                keep.append(term)
            else:
                undecided.append(term)
        if undecided:
            sims = self._similarity(undecided, [spec.head or spec.text, *positive])
            for term, sim in zip(undecided, sims, strict=True):
                if sim >= self.tau_excl:
                    excluded.append((term, "embedding"))
                else:
                    keep.append(term)
        for neg in spec.negated:
            if _same_object(neg, spec):
                continue  # a size-only contrast: resolved by the size rule, not by conflict
            phrase = neg.canonical() if neg.category or neg.noun else neg.head
            if phrase and phrase not in positive:
                keep.append(phrase)
        order = {t: i for i, t in enumerate(_candidate_terms(spec))}
        negative = sorted(dict.fromkeys(keep), key=lambda t: order.get(t, len(order)))
        return PromptSet(
            spec=spec,
            positive=positive,
            negative=tuple(negative),
            excluded=tuple(excluded),
            verify=equivalent_prompts(spec, positive),
        )

    def _embed(self, texts: list[str]) -> np.ndarray:
        with self._lock:
            found = {t: self._text[t] for t in texts if t in self._text}
            for t in found:
                self._text.move_to_end(t)
        missing = [t for t in dict.fromkeys(texts) if t not in found]
        if missing:
            vectors = np.asarray(self.backend.embed_text(missing), dtype=np.float32)
            vectors = vectors / np.maximum(np.linalg.norm(vectors, axis=1, keepdims=True), 1e-12)
            found.update(zip(missing, vectors, strict=True))
            with self._lock:
                self._text.update(zip(missing, vectors, strict=True))
                while len(self._text) > _TEXT_CACHE_FACTOR * self.cache_size:
                    self._text.popitem(last=False)
        return np.stack([found[t] for t in texts])

    def _similarity(self, terms: list[str], references: list[str]) -> np.ndarray:
        """Max cosine of each term with any reference text."""
        vectors = self._embed(terms + references)
        sims = vectors[: len(terms)] @ vectors[len(terms) :].T
        return sims.max(axis=1)
