"""Parse an operator's free-form target description into a :class:`TargetSpec` (paper section 3.2.1).

The parser is rule-based and general: it tokenises, normalises colour compounds ("pink-purple"),
maps words to the vocabulary of :mod:`grounding_service.vocabulary` (longest phrase first), splits
the text into positive and negated scopes ("not the magenta point", "instead of the small one",
"ignore the boats"), groups each scope into noun phrases and takes the first noun phrase of the
positive scope as the target. Words it does not know (verbs, filler) are ignored.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Literal

from grounding_service import vocabulary as V
from services.errors import InputError

#: Longest description accepted, in characters (the wire contract's DescriptionMessage limit).
MAX_DESCRIPTION_CHARS = 2000
#: Parsed descriptions kept in memory (specs are immutable).
PARSE_CACHE_SIZE = 1024
#: Longest phrase (in words) of any vocabulary entry; bounds the longest-first matcher.
_MAX_PHRASE_WORDS = max(len(k.split()) for k in (*V.CATEGORY_SYNONYMS, *V.COLOUR_NAMES, *V.NEGATION_CUES))
_CONJUNCTIONS = frozenset(("and", "or", "nor", "&"))
_ARTICLES = frozenset(("the", "a", "an", "that", "this", "those", "these", "any", "some", "my", "your"))
#: Words that end a negated scope once it holds an object ("go past the red buoy to the green one").
_SCOPE_END_PREPOSITIONS = frozenset(("to", "toward", "towards", "onto", "into"))
_COLOUR_SUFFIXES = ("coloured", "colored", "colour", "color", "hued", "tinted", "toned", "painted")
_Size = Literal["large", "small"]


@dataclass(frozen=True)
class TargetSpec:
    """What a description asks for.

    Attributes:
        text: The original wording.
        head: The target's core noun phrase as written, lower-case ("bright magenta point marker").
        category: A scene category (``vocabulary.CATEGORIES``), a parent ("vessel" | "marker"), or None.
        parent: The parent category ("vessel" | "marker") or None.
        colour: A colour class (``vocabulary.COLOUR_CLASSES``) or None.
        size: "large" | "small" | None.
        superlative: True for comparative/superlative size words ("larger", "smallest").
        attributes: Canonical attributes ("bright", "floating", "navigation", "left", ...).
        negated: Objects the instruction excludes or contrasts with the target.
        noun: An object noun outside the scene vocabulary ("lighthouse") when no category was found.
    """

    text: str
    head: str = ""
    category: str | None = None
    parent: str | None = None
    colour: str | None = None
    size: _Size | None = None
    superlative: bool = False
    attributes: tuple[str, ...] = ()
    negated: tuple[TargetSpec, ...] = ()
    noun: str | None = None

    @property
    def is_empty(self) -> bool:
        """True when the spec names nothing the scene vocabulary knows (no category, colour or size)."""
        return self.category is None and self.colour is None and self.size is None

    def canonical(self) -> str:
        """Canonical phrase: size, colour and category noun ("large green buoy")."""
        words = [
            self.size or "",
            self.colour or "",
            V.CATEGORY_NOUNS.get(self.category or "", self.noun or ""),
        ]
        return " ".join(w for w in words if w) or self.head


@dataclass
class _Item:
    """One matched token or phrase."""

    kind: (
        str  # colour | category | size | attribute | generic | nonscene | conj | break | rel | punct | other
    )
    value: str
    surface: str
    superlative: bool = False
    extra: tuple[str, ...] = field(default_factory=tuple)


# --------------------------------------------------------------------------- tokenising
def _normalise(text: str) -> str:
    text = unicodedata.normalize("NFKC", text).lower()
    text = text.replace("\u2019", "'").replace("\u2018", "'").replace("\u2013", "-").replace("\u2014", " , ")
    return text


def _tokens(text: str) -> list[str]:
    """Words (letters, digits, apostrophes, inner hyphens) and clause punctuation."""
    return re.findall(r"[^\W\d_]+(?:['\-][^\W\d_]+)*|\d+|[,;.!?:&]", text)


def _singular(word: str) -> str:
    for known in (V.CATEGORY_SYNONYMS, V.COLOUR_NAMES, V.NON_SCENE_NOUNS, V.GENERIC_NOUNS):
        if word in known:
            return word
    for cut in ("es", "s"):
        if word.endswith(cut) and len(word) > len(cut) + 2:
            stem = word[: -len(cut)]
            if stem in V.CATEGORY_SYNONYMS or stem in V.NON_SCENE_NOUNS or stem in V.GENERIC_NOUNS:
                return stem
    return word


def _colour_of(word: str) -> str | None:
    """Colour class of one word, including ``-ish`` forms ("reddish") and ``gray`` spelling."""
    if word in V.COLOUR_NAMES:
        return V.COLOUR_NAMES[word]
    if word in V.COLOUR_ISH:
        return V.COLOUR_ISH[word]
    for suffix in ("ish", "est", "er"):  # reddish, greenest, redder
        if word.endswith(suffix) and len(word) > len(suffix) + 2:
            stem = word[: -len(suffix)]
            for cand in (stem, stem + "e", stem[:-1]):
                if cand in V.COLOUR_NAMES:
                    return V.COLOUR_NAMES[cand]
    return None


def _blend(colours: list[str]) -> str:
    """One colour class for a colour compound: a listed blend, else the last (head) colour."""
    distinct = list(dict.fromkeys(colours))
    if len(distinct) == 2 and frozenset(distinct) in V.COLOUR_BLENDS:
        return V.COLOUR_BLENDS[frozenset(distinct)]
    return distinct[-1]


def _expand_hyphens(tokens: list[str]) -> list[str]:
    """Resolve hyphenated words: colour compounds become one colour class, others split into words."""
    out: list[str] = []
    for token in tokens:
        if "-" not in token:
            out.append(token)
            continue
        parts = [p for p in token.split("-") if p]
        parts = [p for p in parts if p not in _COLOUR_SUFFIXES] or parts
        colours = [_colour_of(p) for p in parts if p not in V.COLOUR_SHADES and p != "and"]
        if parts and all(c is not None for c in colours) and colours:
            out.append(_blend([c for c in colours if c]) + "\u0000" + token)  # keep the surface form
        else:
            out.extend(parts)
    return out


def _match(tokens: list[str]) -> list[_Item]:
    """Longest-first match of vocabulary phrases over the token list."""
    items: list[_Item] = []
    i = 0
    while i < len(tokens):
        raw = tokens[i]
        if "\u0000" in raw:  # a resolved colour compound
            value, surface = raw.split("\u0000", 1)
            items.append(_Item("colour", value, surface))
            i += 1
            continue
        hit = None
        for n in range(min(_MAX_PHRASE_WORDS, len(tokens) - i), 1, -1):
            words = tokens[i : i + n]
            if any("\u0000" in w for w in words):
                continue
            phrase = " ".join(words)
            phrase_s = " ".join(words[:-1] + [_singular(words[-1])])
            for cand in (phrase, phrase_s):
                if cand in V.NEGATION_CUES:
                    hit = (_Item("neg", cand, phrase), n)
                elif cand in V.CATEGORY_SYNONYMS:
                    hit = (_Item("category", V.CATEGORY_SYNONYMS[cand], phrase), n)
                elif cand in V.COLOUR_NAMES:
                    hit = (_Item("colour", V.COLOUR_NAMES[cand], phrase), n)
                elif cand in V.NON_SCENE_NOUNS:
                    hit = (_Item("nonscene", cand, phrase), n)
                if hit:
                    break
            if hit:
                break
        if hit is None:
            hit = (_word_item(raw), 1)
        items.append(hit[0])
        i += hit[1]
    return _merge_colour_conjunctions(items)


def _word_item(raw: str) -> _Item:
    word = _singular(raw)
    if raw in ",;.!?:":
        return _Item("punct", raw, raw)
    if raw in V.NEGATION_CUES:
        return _Item("neg", raw, raw)
    if word in V.CATEGORY_SYNONYMS:
        return _Item("category", V.CATEGORY_SYNONYMS[word], raw)
    if raw in V.SIZE_WORDS:
        size, sup = V.SIZE_WORDS[raw]
        return _Item("size", size, raw, superlative=sup)
    colour = _colour_of(raw)
    if colour is not None:
        return _Item("colour", colour, raw)
    if raw in V.COLOUR_SHADES and raw not in V.ATTRIBUTE_WORDS:
        return _Item("shade", raw, raw)
    if raw in V.ATTRIBUTE_WORDS:
        return _Item("attribute", V.ATTRIBUTE_WORDS[raw], raw)
    if word in V.GENERIC_NOUNS:
        return _Item("generic", word, raw)
    if word in V.NON_SCENE_NOUNS:
        return _Item("nonscene", word, raw)
    if raw in _CONJUNCTIONS:
        return _Item("conj", raw, raw)
    if raw in V.CLAUSE_BREAKS:
        return _Item("break", raw, raw)
    if raw in V.RELATION_WORDS:
        return _Item("rel", raw, raw)
    return _Item("other", raw, raw)


def _merge_colour_conjunctions(items: list[_Item]) -> list[_Item]:
    """ "red and white" is one multi-colour modifier, not two clauses."""
    out: list[_Item] = []
    i = 0
    while i < len(items):
        it = items[i]
        if (
            it.kind == "colour"
            and i + 2 < len(items)
            and items[i + 1].kind == "conj"
            and items[i + 2].kind == "colour"
        ):
            both = (it.value, items[i + 2].value)
            out.append(_Item("colour", both[0], f"{it.surface} and {items[i + 2].surface}", extra=both))
            i += 3
            continue
        # "navy ship": "navy" names the owner, not the colour
        if (
            it.kind == "colour"
            and it.surface == "navy"
            and i + 1 < len(items)
            and items[i + 1].kind == "category"
            and V.PARENTS.get(items[i + 1].value, items[i + 1].value) == "vessel"
        ):
            it = _Item("attribute", "naval", "navy")
        out.append(it)
        i += 1
    return out


# --------------------------------------------------------------------------- scopes and noun phrases
def _scopes(items: list[_Item]) -> tuple[list[_Item], list[list[_Item]]]:
    """Split items into the positive scope and negated scopes."""
    positive: list[_Item] = []
    negated: list[list[_Item]] = []
    current: list[_Item] | None = None
    content = False
    for idx, it in enumerate(items):
        if it.kind == "neg":
            current, content = [], False
            negated.append(current)
            continue
        if current is not None:
            is_content = it.kind in ("category", "colour", "size", "generic", "nonscene")
            ends = False
            if content and it.kind in ("punct", "break"):
                ends = True
            elif content and it.kind == "conj":
                nxt = items[idx + 1] if idx + 1 < len(items) else None
                ends = nxt is None or nxt.kind in ("break", "neg")  # "and move to ..." returns to positive
            elif content and it.surface in _SCOPE_END_PREPOSITIONS:
                prev = items[idx - 1].surface if idx else ""
                ends = prev not in ("close", "next", "near", "due", "up")
            if ends:
                current = None
                positive.append(it)
                continue
            current.append(it)
            content = content or is_content
            continue
        positive.append(it)
    return positive, [n for n in negated if n]


def _groups(items: list[_Item]) -> list[list[_Item]]:
    """Noun-phrase groups: split at relation words, conjunctions and punctuation; noun-less
    groups attach to the previous group ("the buoy that is green", "the boat on the left")."""
    raw: list[list[_Item]] = [[]]
    for it in items:
        if it.kind in ("rel", "conj", "punct", "break"):
            raw.append([])
        else:
            raw[-1].append(it)
    groups: list[list[_Item]] = []
    pending: list[_Item] = []
    for g in raw:
        if not g:
            continue
        if any(it.kind in ("category", "generic", "nonscene") for it in g):
            groups.append(pending + g)
            pending = []
        elif groups:
            groups[-1].extend(g)
        else:
            pending.extend(g)
    if pending:
        groups.append(pending)
    return groups


def _spec_from_group(text: str, group: list[_Item]) -> TargetSpec:
    nouns = [it for it in group if it.kind in ("category", "generic", "nonscene")]
    specific = [it for it in nouns if it.kind == "category" and it.value in V.CATEGORIES]
    parents = [it for it in nouns if it.kind == "category" and it.value in V.PARENT_CATEGORIES]
    category: str | None = None
    noun: str | None = None
    if specific:
        category = specific[-1].value  # English head noun comes last ("marker buoy")
    elif parents:
        category = parents[-1].value
    else:
        others = [it for it in nouns if it.kind == "nonscene"]
        noun = others[0].value if others else None
    colours = [it for it in group if it.kind == "colour"]
    colour = colours[0].value if colours else None
    multi = {c for it in colours for c in (it.extra or (it.value,))}
    attributes = [it.value for it in group if it.kind == "attribute"]
    if "bright" not in attributes and any(it.kind == "shade" and it.value == "bright" for it in group):
        attributes.append("bright")
    if {"red", "white"} <= multi and category in (None, "buoy", "marker", "safe_water_mark"):
        category, colour = "safe_water_mark", "red"  # red/white striped pillar: the safe water mark
    if "striped" in attributes and category in ("buoy", "marker"):
        category = "safe_water_mark"
    if category is None and noun is None and "floating" in attributes and nouns:
        category = "marker"  # "floating magenta object": something afloat, i.e. a marker of some kind
    sizes = [it for it in group if it.kind == "size"]
    size = sizes[0].value if sizes else None
    superlative = bool(sizes and sizes[0].superlative)
    return TargetSpec(
        text=text,
        head=_head_text(group),
        category=category,
        parent=V.PARENTS.get(category, category if category in V.PARENT_CATEGORIES else None)
        if category
        else None,
        colour=colour,
        size=size,  # type: ignore[arg-type]
        superlative=superlative,
        attributes=tuple(dict.fromkeys(attributes)),
        noun=noun,
    )


def _head_text(group: list[_Item]) -> str:
    """Surface words from the first modifier to the last noun of the group's first noun run."""
    keep = ("colour", "size", "attribute", "shade", "category", "generic", "nonscene", "other")
    idx = [i for i, it in enumerate(group) if it.kind in ("category", "generic", "nonscene")]
    start = next((i for i, it in enumerate(group) if it.kind in keep[:-1]), 0)
    end = idx[0] if idx else len(group) - 1
    while end + 1 < len(group) and group[end + 1].kind in ("category", "generic", "nonscene"):
        end += 1
    words = [it.surface for it in group[start : end + 1] if it.kind in keep and it.surface not in _ARTICLES]
    return " ".join(words)


def _inherit(spec: TargetSpec, source: TargetSpec) -> TargetSpec:
    """Resolve "one"-anaphora: a spec without category borrows ``source``'s category (and colour)."""
    if spec.category is not None or spec.noun is not None or source.category is None:
        return spec
    return replace(
        spec,
        category=source.category,
        parent=source.parent,
        colour=spec.colour if spec.colour is not None else (source.colour if spec.size else None),
    )


# --------------------------------------------------------------------------- public API
@lru_cache(maxsize=PARSE_CACHE_SIZE)
def parse_phrase(text: str) -> TargetSpec:
    """Parse a short prompt phrase ("yellow boat", "floating magenta object") without scope handling.

    Never raises: unknown words leave ``category``/``colour`` None.
    """
    items = _match(_expand_hyphens(_tokens(_normalise(text or ""))))
    items = [it for it in items if it.kind not in ("neg", "conj", "punct", "break", "rel")]
    if not items:
        return TargetSpec(text=text or "")
    return _spec_from_group(text, items)


def parse_description(text: str) -> TargetSpec:
    """Parse an operator's description into the target spec, with its negated objects.

    Args:
        text: Free-form English, e.g. "Move toward the yellow vessel, not the magenta point."

    Returns:
        The target spec; ``negated`` holds excluded/contrasted objects. A description with no known
        word yields an empty spec (``is_empty``), which grounds to no target.

    Raises:
        InputError: ``text`` is empty, whitespace-only, longer than ``MAX_DESCRIPTION_CHARS`` or has
            no letters.
    """
    if not isinstance(text, str):
        raise InputError(f"description must be a string, got {type(text).__name__}")
    if not text.strip():
        raise InputError("description is empty: describe the target, e.g. 'the yellow patrol boat'")
    if len(text) > MAX_DESCRIPTION_CHARS:
        raise InputError(f"description is {len(text)} characters long; the limit is {MAX_DESCRIPTION_CHARS}")
    if not any(ch.isalpha() for ch in text):
        raise InputError(f"description {text[:40]!r} has no letters: describe the target in words")
    return _parse_valid(text)


@lru_cache(maxsize=PARSE_CACHE_SIZE)
def _parse_valid(text: str) -> TargetSpec:
    """Parse a validated description (cached: a vehicle repeats its description every refresh)."""
    items = _match(_expand_hyphens(_tokens(_normalise(text))))
    positive, negated_scopes = _scopes(items)
    groups = _groups(positive)
    with_noun = [g for g in groups if any(it.kind in ("category", "generic", "nonscene") for it in g)]
    with_content = [g for g in groups if any(it.kind in ("colour", "size") for it in g)]
    head_group = (with_noun or with_content or [[]])[0]
    target = _spec_from_group(text, head_group) if head_group else TargetSpec(text=text)
    # Attributes stated elsewhere in the positive scope still describe the target.
    extra_attr = [it.value for g in groups if g is not head_group for it in g if it.kind == "attribute"]
    if extra_attr:
        target = replace(target, attributes=tuple(dict.fromkeys((*target.attributes, *extra_attr))))

    negated: list[TargetSpec] = []
    for scope in negated_scopes:
        for group in _groups(scope):
            spec = _spec_from_group(" ".join(it.surface for it in group), group)
            if not spec.is_empty or spec.noun:
                negated.append(spec)
    if target.category is None and target.noun is None:
        for neg in negated:
            if neg.category is not None:
                target = replace(target, category=neg.category, parent=neg.parent)
                break
    negated = [_inherit(n, target) for n in negated]
    target = _size_from_contrast(target, negated)
    return replace(target, negated=tuple(negated))


def _size_from_contrast(target: TargetSpec, negated: list[TargetSpec]) -> TargetSpec:
    """ "instead of the small one" without a size word of its own means the large one."""
    if target.size is not None:
        return target
    for neg in negated:
        same = neg.category == target.category and (neg.colour in (None, target.colour))
        if neg.size is not None and same:
            opposite: _Size = "large" if neg.size == "small" else "small"
            return replace(target, size=opposite, superlative=True)
    return target
