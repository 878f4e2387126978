"""Parse an operator's free-form target description into a :class:`TargetSpec` (paper section 3.2.1).

The parser is rule-based and general. In order:

1. normalise (Unicode, case, quotes, contractions: "isn't" -> "is not") and tokenise;
2. resolve hyphenated words: colour compounds ("purple-pink", "yellow-hulled", "lime-coloured")
   become one colour, others split into words;
3. (descriptions only) correct abbreviations and typos of vocabulary words by a general rule
   (:func:`correct_word`: a vowel-less abbreviation that is a subsequence of one vocabulary word,
   "grn"; else Damerau-Levenshtein distance with a length-dependent bound, "yelow", "bouy"), never
   touching known English words;
4. match vocabulary phrases longest-first (:mod:`grounding_service.vocabulary`): colours, categories,
   shapes, sizes, attributes, negation and relation cues, references to the own vehicle;
5. split into the positive scope, negated scopes ("not the red one", "rather than the tug", "ignore
   the boats and the tug") and relation references ("left of the tug", "closest to the quay");
6. group each scope into noun phrases and take the first noun phrase of the positive scope that is
   not the own vehicle ("our boat", "the vessel I'm on", "us") as the target;
7. (descriptions only) a head noun the lexicon does not know goes to the sentence encoder
   (:mod:`grounding_service.text_encoder`): nearest lexicon entry by cosine, accepted at
   :data:`ENCODER_MIN_COSINE` or above.

Words it does not know otherwise (verbs, politeness, filler) are ignored. Descriptions are cached.
"""

from __future__ import annotations

import re
import threading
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
#: A head noun outside the lexicon is read as the nearest lexicon entry when their sentence-
#: embedding cosine reaches this (all-MiniLM-L6-v2; single words of unrelated meaning score
#: below about 0.5, near-synonyms 0.6-0.8).
ENCODER_MIN_COSINE = 0.62
#: ... and beats the best entry of any other class by at least this margin.
ENCODER_MIN_MARGIN = 0.03
#: Typo rule: the largest edit distance accepted for a word of n letters.
_TYPO_BOUNDS = ((3, 0), (7, 1))  # up to 3 letters: none; 4-7: one; longer: two
_TYPO_LONG_BOUND = 2

_ARTICLES = frozenset(("the", "a", "an", "that", "this", "those", "these", "any", "some", "each", "either"))
_DETERMINERS = _ARTICLES | V.OWN_POSSESSIVES
_CONJUNCTIONS = frozenset(("and", "or", "nor", "&", "plus"))
#: Words that end a negated scope once it holds an object ("go past the red buoy to the green one").
_SCOPE_END_PREPOSITIONS = frozenset(("to", "toward", "towards", "onto", "into", "for"))
_NOUN_KINDS = frozenset(("category", "generic", "nonscene", "shape_noun", "part"))
_CONTENT_KINDS = _NOUN_KINDS | {"colour", "size", "shape"}
_Size = Literal["large", "small"]
_VOWELS = frozenset("aeiou")
_CONTRACTIONS = (
    (re.compile(r"\bwon't\b"), "will not"),
    (re.compile(r"\bcan't\b"), "can not"),
    (re.compile(r"\bshan't\b"), "shall not"),
    (re.compile(r"\b(\w+)n't\b"), r"\1 not"),
    (re.compile(r"\bdont\b"), "do not"),
)


@dataclass(frozen=True)
class Relation:
    """A spatial relation of the target to another object ("left of the tug", "closest to us").

    Attributes:
        kind: "left_of" | "right_of" | "in_front_of" | "behind" | "near" | "between" | "opposite" |
            "nearest_to" | "farthest_from" | "above" | "below".
        reference: The reference object (``None`` when it is the own vehicle).
        own_vehicle: True when the reference is the vehicle being steered ("in front of us").
    """

    kind: str
    reference: TargetSpec | None = None
    own_vehicle: bool = False


@dataclass(frozen=True)
class TargetSpec:
    """What a description asks for.

    Attributes:
        text: The original wording.
        head: The target's core noun phrase as written, lower-case, typos corrected ("bright magenta
            point marker").
        category: A scene category (``vocabulary.CATEGORIES``), a parent ("vessel" | "marker"), or None.
        parent: The parent category ("vessel" | "marker") or None.
        colour: A colour class (``vocabulary.COLOUR_CLASSES``) or None.
        size: "large" | "small" | None.
        superlative: True for comparative/superlative size words ("larger", "smallest").
        attributes: Canonical attributes ("bright", "floating", "navigation", "left", ...).
        negated: Objects the instruction excludes or contrasts with the target.
        noun: An object noun outside the scene vocabulary ("lighthouse") when no category was found.
        shape: A shape word's shape (``vocabulary.SHAPES``: "sphere", "cylinder", "pillar", "cone").
        relations: Spatial relations to other objects; the reference objects are never the target.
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
    shape: str | None = None
    relations: tuple[Relation, ...] = ()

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

    # colour | category | shape | shape_noun | size | attribute | shade | generic | nonscene | part |
    # own | neg | relcue | det | conj | break | rel | punct | other
    kind: str
    value: str
    surface: str
    superlative: bool = False
    extra: tuple[str, ...] = field(default_factory=tuple)


# --------------------------------------------------------------------------- tokenising
def _normalise(text: str) -> str:
    text = unicodedata.normalize("NFKC", text).lower()
    text = text.replace("\u2019", "'").replace("\u2018", "'").replace("\u2013", "-").replace("\u2014", " , ")
    text = text.replace("_", " ")
    text = re.sub(r"\s[-\u2010-\u2015]+\s", " , ", text)  # a spaced dash separates clauses like a comma
    for pattern, repl in _CONTRACTIONS:
        text = pattern.sub(repl, text)
    return text


def _tokens(text: str) -> list[str]:
    """Words (letters, apostrophes, inner hyphens) and clause punctuation; digits are dropped."""
    return re.findall(r"[^\W\d_]+(?:['\-][^\W\d_]+)*|[,;.!?:&]", text)


def _singular(word: str) -> str:
    for known in (V.CATEGORY_SYNONYMS, V.COLOUR_NAMES, V.NON_SCENE_NOUNS, V.GENERIC_NOUNS, V.SHAPE_WORDS):
        if word in known:
            return word
    for cut in ("es", "s"):
        if word.endswith(cut) and len(word) > len(cut) + 2:
            stem = word[: -len(cut)]
            if (
                stem in V.CATEGORY_SYNONYMS
                or stem in V.NON_SCENE_NOUNS
                or stem in V.GENERIC_NOUNS
                or stem in V.SHAPE_WORDS
                or stem in V.PART_NOUNS
            ):
                return stem
    return word


def _colour_of(word: str, table: dict[str, str] = V.COLOUR_NAMES) -> str | None:
    """Colour class of one word, including derived forms ("reddish", "pinky", "greenest")."""
    if word in table:
        return table[word]
    for suffix in ("ish", "y", "ey", "est", "er"):  # reddish, pinky, purpley, greenest, redder
        if word.endswith(suffix) and len(word) > len(suffix) + 2:
            stem = word[: -len(suffix)]
            for cand in (stem, stem + "e", stem[:-1]):
                if cand in table and len(cand) >= 3:
                    return table[cand]
    return None


def _compound_colour(parts: list[str]) -> str | None:
    """Colour class of colour words written together ("purple-pink", "dark-green", "blue grey").

    The whole compound is looked up in the colour table first; else shade words are dropped and the
    last (head) colour names the class, as in English ("bluish green" is a green).
    """
    whole = " ".join(parts)
    if whole in V.COLOUR_TABLE_CLASSES and whole not in V.COLOUR_OTHER_SENSES:
        return V.COLOUR_TABLE_CLASSES[whole]
    colours = [
        _colour_of(p, V.COLOUR_TABLE_CLASSES) for p in parts if p not in V.COLOUR_SHADES and p != "and"
    ]
    if not colours or any(c is None for c in colours):
        return None
    return colours[-1]


def _expand_hyphens(tokens: list[str]) -> list[str]:
    """Resolve hyphenated words: colour compounds become one colour class, others split into words."""
    out: list[str] = []
    for token in tokens:
        if "-" not in token:
            out.append(token)
            continue
        parts = [p for p in token.split("-") if p]
        if "and" in parts:  # "red-and-white": two colours, as if written apart
            out.extend(parts)
            continue
        if " ".join(parts) in V.SHAPE_WORDS or " ".join(parts) in V.CATEGORY_SYNONYMS:
            out.extend(parts)  # "ball shaped", "coast guard": matched as a phrase
            continue
        tail = parts[-1] if len(parts) > 1 else ""
        body = parts[:-1] if (tail in V.COLOUR_SUFFIXES or tail in V.PART_NOUNS) else parts
        colour = _compound_colour(body) if body else None
        if colour is not None and (body is not parts or len(parts) > 1):
            out.append(colour + "\u0000" + token)  # keep the surface form
        else:
            out.extend(parts)
    return out


# --------------------------------------------------------------------------- typos and abbreviations
def _osa_distance(a: str, b: str, bound: int) -> int:
    """Optimal-string-alignment (Damerau-Levenshtein) distance, or ``bound + 1`` when above ``bound``."""
    if abs(len(a) - len(b)) > bound:
        return bound + 1
    prev2: list[int] = []
    prev = list(range(len(b) + 1))
    for i in range(1, len(a) + 1):
        cur = [i] + [0] * len(b)
        for j in range(1, len(b) + 1):
            cost = 0 if a[i - 1] == b[j - 1] else 1
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + cost)
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                cur[j] = min(cur[j], prev2[j - 2] + 1)
        if min(cur) > bound:
            return bound + 1
        prev2, prev = prev, cur
    return prev[-1]


def _typo_bound(n: int) -> int:
    for length, bound in _TYPO_BOUNDS:
        if n <= length:
            return bound
    return _TYPO_LONG_BOUND


@lru_cache(maxsize=1)
def _content_words() -> tuple[str, ...]:
    """Vocabulary words a typo may stand for: words naming colours, objects, shapes, sizes, cues."""
    words: set[str] = set()
    for table in (V.COLOUR_NAMES, V.CATEGORY_SYNONYMS, V.SHAPE_WORDS, V.SIZE_WORDS, V.NON_SCENE_NOUNS):
        words.update(k for k in table if k.isalpha() and len(k) >= 3)  # whole entries, not parts of phrases
    words.update(("ignore", "avoid", "except", "instead", "rather", "between", "behind", "beside", "nearest"))
    words.update(("closest", "farthest", "furthest", "left", "right", "striped", "floating"))
    return tuple(sorted(words))


@lru_cache(maxsize=1)
def _known_words() -> frozenset[str]:
    """Words never corrected: the vocabulary's and the sentence encoder's whole-word lexicon."""
    from grounding_service import text_encoder

    try:
        english = text_encoder.word_pieces()
    except Exception:  # noqa: BLE001 - without the wheel, only the vocabulary protects words
        english = frozenset()
    return V.lexicon_words() | english | frozenset(V.COLOUR_TABLE)


def _is_subsequence(short: str, long: str) -> bool:
    it = iter(long)
    return all(ch in it for ch in short)


#: Words an abbreviation or typo most likely stands for when several fit equally well.
_CORE_WORDS = frozenset(
    (*V.COLOUR_CLASSES, "gray", "pink", "purple", "brown", "large", "small", "big", "little")
    + tuple(
        c
        for c in V.CATEGORY_SYNONYMS
        if c.isalpha() and c in {*V.CATEGORIES, *V.PARENT_CATEGORIES, "tug", "boat", "ship"}
    )
)


def _pick(cands: list[str], word: str) -> str | None:
    """The one reading of several equally close candidates: the same colour class or word, the
    candidate sharing most letters in order with ``word``, then a core word; else None."""
    if len({V.COLOUR_NAMES.get(c, c) for c in cands}) == 1:
        return min(cands)
    overlap = {c: _lcs(word, c) for c in cands}
    top = max(overlap.values())
    cands = [c for c in cands if overlap[c] == top]
    if len({V.COLOUR_NAMES.get(c, c) for c in cands}) == 1:
        return min(cands)
    core = [c for c in cands if c in _CORE_WORDS]
    return core[0] if len(core) == 1 else None


def _lcs(a: str, b: str) -> int:
    prev = [0] * (len(b) + 1)
    for ch in a:
        cur = [0]
        for j, other in enumerate(b):
            cur.append(prev[j] + 1 if ch == other else max(prev[j + 1], cur[j]))
        prev = cur
    return prev[-1]


@lru_cache(maxsize=8192)
def correct_word(word: str) -> str:
    """The vocabulary word an abbreviation or typo stands for, else ``word`` unchanged.

    * Abbreviation: a word of 3+ letters that is a subsequence of a vocabulary word with the same
      first letter and at least half its length, without vowels ("grn" -> green, "blk" -> black,
      "sml" -> small) or with the same last letter ("mgnta" -> magenta): the shortest such word.
    * Typo: the vocabulary word within the length-dependent edit distance (0 for 1-3 letters, 1 for
      4-7, 2 for longer; a transposition counts once): the closest.

    Ties go to the candidate sharing most letters with ``word``, then to a core word (a colour
    class, size class or category); otherwise the word is left alone. Known English words (the
    vocabulary and the sentence encoder's whole-word lexicon) are never changed.
    """
    if not word.isalpha() or len(word) < 3 or word in _known_words() or _singular(word) != word:
        return word
    if word.endswith("s") and word[:-1] in _known_words():
        return word
    if word.endswith("s") and len(word) > 4:
        stem = correct_word(word[:-1])
        if stem != word[:-1]:
            return stem + "s"  # "bouys" -> "buoys"
    bound = _typo_bound(len(word))
    candidates = _content_words()
    if bound == 0:  # short words: one missing letter only ("bal" -> ball)
        fits = [
            c for c in candidates if len(c) == len(word) + 1 and c[0] == word[0] and _is_subsequence(word, c)
        ]
        picked = _pick(fits, word) if fits else None
        if picked is not None:
            return picked
    best_d, best_words = bound + 1, []
    for cand in candidates if bound else ():
        if abs(len(cand) - len(word)) > bound:
            continue
        d = _osa_distance(word, cand, min(bound, best_d))
        if d < best_d:
            best_d, best_words = d, [cand]
        elif d == best_d and d <= bound:
            best_words.append(cand)
    if best_words and best_d <= bound:
        picked = _pick(best_words, word)
        if picked is not None:
            return picked
    vowelless = not (set(word) & _VOWELS)
    subs = [
        c
        for c in candidates
        if c[0] == word[0]
        and len(c) > len(word)
        and 2 * len(word) >= len(c)
        and (vowelless or (c[-1] == word[-1] and len(word) >= 4))
        and _is_subsequence(word, c)
    ]
    if subs:
        shortest = min(len(c) for c in subs)
        picked = _pick([c for c in subs if len(c) == shortest], word)
        if picked is not None:
            return picked
    return word


def _correct(tokens: list[str]) -> list[str]:
    return [t if "\u0000" in t or not t.isalpha() else correct_word(t) for t in tokens]


# --------------------------------------------------------------------------- matching
_PHRASE_TABLES: tuple[tuple[str, object], ...] = (
    ("neg", frozenset(V.NEGATION_CUES)),
    ("relcue", V.RELATION_CUES),
    ("own", V.OWN_VEHICLE_PHRASES),
    ("category", V.CATEGORY_SYNONYMS),
    ("shape", V.SHAPE_WORDS),
    ("colour", V.COLOUR_NAMES),
    ("nonscene", V.NON_SCENE_NOUNS),
)
#: Longest phrase (in words) of any vocabulary entry; bounds the longest-first matcher.
_MAX_PHRASE_WORDS = max(len(k.split()) for _, table in _PHRASE_TABLES for k in table)  # type: ignore[attr-defined]


def _phrase_item(kind: str, phrase: str, surface: str) -> _Item:
    if kind == "category":
        return _Item("category", V.CATEGORY_SYNONYMS[phrase], surface)
    if kind == "colour":
        return _Item("colour", V.COLOUR_NAMES[phrase], surface)
    if kind == "shape":
        return _shape_item(phrase, surface)
    if kind == "relcue":
        return _Item("relcue", V.RELATION_CUES[phrase], surface)
    return _Item(kind, phrase, surface)


def _shape_item(word: str, surface: str) -> _Item:
    shape = V.SHAPE_WORDS[word]
    return _Item("shape" if word in V.SHAPE_ADJECTIVES else "shape_noun", shape, surface)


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
                for kind, table in _PHRASE_TABLES:
                    if cand in table:  # type: ignore[operator]
                        hit = (_phrase_item(kind, cand, phrase), n)
                        break
                if hit:
                    break
            if hit is None and n >= 2 and words[-1] in V.COLOUR_SUFFIXES:
                colour = _compound_colour(words[:-1])  # "lime coloured", "sand coloured"
                if colour is not None:
                    hit = (_Item("colour", colour, phrase), n)
            if hit:
                break
        if hit is None:
            hit = (_word_item(raw), 1)
        items.append(hit[0])
        i += hit[1]
    return _fix_items(items)


def _word_item(raw: str) -> _Item:
    word = _singular(raw)
    if raw in ",;.!?:":
        return _Item("punct", raw, raw)
    if raw in V.NEGATION_CUES:
        return _Item("neg", raw, raw)
    if raw in V.OWN_VEHICLE_PHRASES:
        return _Item("own", raw, raw)
    if raw in V.RELATION_CUES:
        return _Item("relcue", V.RELATION_CUES[raw], raw)
    if word in V.CATEGORY_SYNONYMS:
        return _Item("category", V.CATEGORY_SYNONYMS[word], raw)
    if word in V.SHAPE_WORDS:
        return _shape_item(word, raw)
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
    if word in V.PART_NOUNS:
        return _Item("part", V.PART_NOUNS[word] or "", raw)
    if word in V.GENERIC_NOUNS:
        return _Item("generic", word, raw)
    if word in V.NON_SCENE_NOUNS:
        return _Item("nonscene", word, raw)
    if raw in _DETERMINERS:
        return _Item("det", raw, raw)
    if raw in _CONJUNCTIONS:
        return _Item("conj", raw, raw)
    if raw in V.CLAUSE_BREAKS:
        return _Item("break", raw, raw)
    if raw in V.RELATION_WORDS:
        return _Item("rel", raw, raw)
    return _Item("other", raw, raw)


_MODIFIER_KINDS = frozenset(("colour", "size", "shape", "shade", "attribute", "det"))


def _fix_items(items: list[_Item]) -> list[_Item]:
    """Context rules over matched items: colour conjunctions, shade + colour, ambiguous words."""
    out: list[_Item] = []
    i = 0
    n = len(items)
    while i < n:
        it = items[i]
        prev = out[-1] if out else None
        nxt = items[i + 1] if i + 1 < n else None
        # "red and white": one two-colour modifier, not two clauses
        if (
            it.kind == "colour"
            and i + 2 < n
            and items[i + 1].kind == "conj"
            and items[i + 2].kind == "colour"
        ):
            both = (it.value, items[i + 2].value)
            out.append(_Item("colour", both[0], f"{it.surface} and {items[i + 2].surface}", extra=both))
            i += 3
            continue
        # "dark green", "light grey": the shade belongs to the colour
        if (
            it.kind in ("shade", "attribute")
            and it.surface in V.COLOUR_SHADES
            and nxt
            and nxt.kind == "colour"
        ):
            out.append(_Item("shade", it.surface, it.surface))
            i += 1
            continue
        # "navy ship": "navy" names the owner, not the colour
        if (
            it.kind == "colour"
            and it.surface == "navy"
            and nxt is not None
            and nxt.kind == "category"
            and V.PARENTS.get(nxt.value, nxt.value) == "vessel"
        ):
            it = _Item("attribute", "naval", "navy")
        # "a red can" is a shape; "you can go" is not
        if it.kind in ("shape", "shape_noun") and it.surface in V.AMBIGUOUS_SHAPE_WORDS:
            slot = (
                prev is not None
                and (
                    prev.kind in _MODIFIER_KINDS
                    or (prev.kind == "generic" and prev.value not in ("it", "one"))
                )
            ) or (nxt is not None and nxt.kind in ("category", "shape_noun"))
            if not slot:
                it = _Item("other", it.surface, it.surface)
        # "near the tug" is a relation, "the near buoy" a position
        if it.kind == "relcue" and it.surface in V.RELATION_NEEDS_REFERENCE:
            refers = nxt is not None and (nxt.kind in ("det", "own") or nxt.kind in _CONTENT_KINDS)
            if not refers or (prev is not None and prev.kind == "det"):
                word = it.surface
                it = (
                    _Item("attribute", V.ATTRIBUTE_WORDS[word], word)
                    if word in V.ATTRIBUTE_WORDS
                    else _Item("rel", word, word)
                )
        out.append(it)
        i += 1
    return _mark_own_vehicle(out)


#: Motion verbs of a command ("the boat to go to ...").
_MOTION_VERBS = frozenset(
    (
        "go",
        "head",
        "move",
        "steer",
        "sail",
        "proceed",
        "travel",
        "drive",
        "navigate",
        "approach",
        "reach",
        "get",
        "come",
        "make",
        "motor",
        "cruise",
        "pull",
        "turn",
        "continue",
        "stop",
        "arrive",
    )
)
#: Words of a first-person clause that put the speaker on a vessel ("the boat we're on").
_ABOARD_WORDS = frozenset(
    (
        "on",
        "in",
        "aboard",
        "onboard",
        "inside",
        "riding",
        "ride",
        "steering",
        "steer",
        "driving",
        "drive",
        "controlling",
        "control",
        "piloting",
        "pilot",
        "commanding",
        "command",
        "operating",
        "operate",
        "sailing",
        "crewing",
        "helming",
        "manning",
        "using",
        "in charge of",
    )
)
#: Words after a vessel noun that make it the subject of the command ("the boat should go ...").
_SUBJECT_VERBS = frozenset(
    (
        "should",
        "must",
        "will",
        "shall",
        "needs",
        "need",
        "has",
        "have",
        "can",
        "could",
        "would",
        "may",
        "might",
        "ought",
        "goes",
        "heads",
        "moves",
        "sails",
        "steers",
        "proceeds",
        "travels",
        "drives",
        "navigates",
        "approaches",
        "reaches",
        "gets",
        "makes",
        "comes",
    )
)


def _is_vessel(it: _Item) -> bool:
    return (it.kind == "category" and V.PARENTS.get(it.value, it.value) == "vessel") or (
        it.kind == "part" and it.value == "vessel"
    )


def _mark_own_vehicle(items: list[_Item]) -> list[_Item]:
    """Vessel nouns that name the own vehicle become ``own`` items: "our boat", "this vessel",
    "the boat we're on", "the vessel that I am steering"."""
    out = list(items)
    for i, it in enumerate(out):
        if not _is_vessel(it):
            continue
        # a possessive or deictic before it, across modifiers ("our little boat")
        j = i - 1
        while j >= 0 and out[j].kind in ("colour", "size", "shape", "shade", "attribute"):
            j -= 1
        owned = j >= 0 and out[j].kind == "det" and out[j].surface in V.OWN_POSSESSIVES
        # a first-person clause right after it, or it is the subject of the command
        after = [x.surface for x in out[i + 1 : i + 6]]
        if after and after[0] in ("that", "which", "where"):
            after = after[1:]
        if after and after[0] in V.FIRST_PERSON and any(w in _ABOARD_WORDS for w in after[1:4]):
            owned = True  # "the boat we're on", "the vessel that I am steering"
        elif after and after[0] in _SUBJECT_VERBS:
            owned = True  # "the boat should go to ..."
        elif len(after) >= 2 and after[0] == "to" and after[1] in _MOTION_VERBS:
            owned = True  # "I'd like the boat to go to ..."
        if owned:
            out[i] = _Item("own", "vessel", it.surface)
    return out


# --------------------------------------------------------------------------- scopes and noun phrases
@dataclass
class _Scopes:
    positive: list[_Item] = field(default_factory=list)
    negated: list[list[_Item]] = field(default_factory=list)
    relations: list[tuple[str, list[_Item]]] = field(default_factory=list)


def _list_continues(items: list[_Item], idx: int) -> bool:
    """After a comma in a negated scope: does a list of objects go on ("ignore A, B and C, ...")?"""
    for it in items[idx + 1 :]:
        if it.kind in ("break", "neg", "relcue") or it.surface in (";", ".", "!", "?", ":"):
            return False
        if it.kind == "punct":
            continue
        if it.kind == "conj":
            return True
    return False


def _scopes(items: list[_Item]) -> _Scopes:
    """Split items into the positive scope, negated scopes and relation references."""
    scopes = _Scopes()
    current: list[_Item] | None = None  # the open negated scope or relation reference
    is_relation = False
    relation_kind = ""
    content = False
    for idx, it in enumerate(items):
        if it.kind == "neg":
            current, content, is_relation = [], False, False
            scopes.negated.append(current)
            continue
        if it.kind == "relcue":
            reference: list[_Item] = []
            relation_kind = it.value
            if current is None or is_relation:
                scopes.relations.append((it.value, reference))
            # inside a negated scope the reference belongs to the negated object: dropped
            current, content, is_relation = reference, False, True
            continue
        if current is not None:
            is_content = it.kind in _CONTENT_KINDS or it.kind == "own"
            ends = False
            nxt = items[idx + 1] if idx + 1 < len(items) else None
            if content and it.kind == "punct":
                ends = not (it.surface == "," and not is_relation and _list_continues(items, idx))
            elif content and it.kind == "break":
                ends = True
            elif content and it.kind == "conj":
                if is_relation:  # "between the tug and the tanker"; "near the tug, and go ..."
                    ends = nxt is None or nxt.kind in ("break", "neg") or relation_kind != "between"
                else:
                    ends = nxt is None or nxt.kind in (
                        "break",
                        "neg",
                    )  # "and move to ..." returns to positive
            elif content and it.surface in _SCOPE_END_PREPOSITIONS:
                prev = items[idx - 1].surface if idx else ""
                ends = prev not in ("close", "next", "near", "due", "up")
            elif content and is_relation and it.kind in ("det", "rel", "other") and it.surface not in ("of",):
                ends = not (idx and items[idx - 1].kind == "conj")  # the reference noun phrase is complete
            if ends:
                current, is_relation = None, False
                scopes.positive.append(it)
                continue
            current.append(it)
            content = content or is_content
            continue
        scopes.positive.append(it)
    scopes.negated = [n for n in scopes.negated if n]
    return scopes


def _groups(items: list[_Item]) -> list[list[_Item]]:
    """Noun-phrase groups: split at relation words, conjunctions and punctuation; noun-less
    groups attach to the previous group ("the buoy that is green", "the boat on the left")."""
    raw: list[list[_Item]] = [[]]
    for it in items:
        if it.surface == "of" and raw[-1] and _generic_only(raw[-1]):
            continue  # partitive: "the largest one of the green buoys" is one noun phrase
        if it.kind in ("rel", "conj", "punct", "break"):
            raw.append([])
        else:
            raw[-1].append(it)
    groups: list[list[_Item]] = []
    pending: list[_Item] = []
    for g in raw:
        if not g:
            continue
        has_noun = any(it.kind in _NOUN_KINDS or it.kind == "own" for it in g)
        part_only = has_noun and all(
            it.kind != "own" and (it.kind not in _NOUN_KINDS or it.kind == "part") for it in g
        )
        if groups and _is_own_group(groups[-1]) and not has_noun:
            pending.extend(g)  # "take us to the yellow one": nothing attaches to the own vehicle
        elif part_only and groups:
            groups[-1].extend(g)  # "the boat with the yellow hull": the part's colour is the boat's
        elif has_noun:
            groups.append(pending + g)
            pending = []
        elif groups:
            groups[-1].extend(g)
        else:
            pending.extend(g)
    if pending:
        groups.append(pending)
    return groups


def _generic_only(group: list[_Item]) -> bool:
    """A noun phrase without a noun of its own, or headed by "one"/"thing" ("the big one")."""
    nouns = [it for it in group if it.kind in _NOUN_KINDS or it.kind == "own"]
    return all(it.kind == "generic" for it in nouns)


def _is_own_group(group: list[_Item]) -> bool:
    """The noun phrase names the own vehicle ("our boat", "us"), generic words aside."""
    nouns = [it for it in group if (it.kind in _NOUN_KINDS or it.kind == "own") and it.kind != "generic"]
    return bool(nouns) and all(it.kind == "own" for it in nouns)


def _spec_from_group(text: str, group: list[_Item]) -> TargetSpec:
    nouns = [it for it in group if it.kind in ("category", "generic", "nonscene", "shape_noun")]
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
        parts = [it for it in group if it.kind == "part" and it.value]
        if noun is None and parts and not any(it.kind == "shape_noun" for it in nouns):
            category = parts[0].value  # "the yellow hull": a vessel
    shapes = [it.value for it in group if it.kind in ("shape", "shape_noun")]
    shape = shapes[-1] if shapes else None
    if shape is not None and noun is None and category in (None, "marker", "buoy"):
        if not (category == "buoy" and shape in ("pillar", "cone")):
            category = V.SHAPE_CATEGORY[shape]  # "magenta sphere", "cylindrical buoy"
    colours = [it for it in group if it.kind == "colour"]
    colour = colours[0].value if colours else None
    multi = {c for it in colours for c in (it.extra or (it.value,))}
    attributes = [it.value for it in group if it.kind == "attribute"]
    for it in group:  # "bright magenta": the shade word of a colour is an attribute as well
        if it.kind in ("shade", "colour"):
            for word in it.surface.split()[:-1] if it.kind == "colour" else [it.value]:
                if word in V.ATTRIBUTE_WORDS and V.ATTRIBUTE_WORDS[word] == "bright":
                    attributes.append("bright")
    if {"red", "white"} <= multi and category in (None, "buoy", "marker", "safe_water_mark"):
        category, colour = "safe_water_mark", "red"  # IALA safe water mark: red and white stripes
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
        shape=shape,
    )


def _head_text(group: list[_Item]) -> str:
    """Surface words from the first modifier to the last noun of the group's first noun run."""
    nouns = ("category", "generic", "nonscene", "shape_noun", "part")
    keep = ("colour", "size", "attribute", "shade", "shape", *nouns, "other")
    idx = [i for i, it in enumerate(group) if it.kind in nouns]
    start = next((i for i, it in enumerate(group) if it.kind in keep[:-1]), 0)
    end = idx[0] if idx else len(group) - 1
    while end + 1 < len(group) and group[end + 1].kind in nouns:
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
        shape=spec.shape if spec.shape is not None else source.shape,
    )


# --------------------------------------------------------------------------- the sentence encoder
_encoder_lock = threading.Lock()


@lru_cache(maxsize=1)
def _lexicon_entries() -> tuple[tuple[str, ...], tuple[tuple[str, str], ...]]:
    """The lexicon the encoder compares unknown nouns with: (phrases, (kind, value) per phrase)."""
    entries: dict[str, tuple[str, str]] = {}
    for phrase, cat in V.CATEGORY_SYNONYMS.items():
        entries[phrase] = ("category", cat)
    for phrase, shape in V.SHAPE_WORDS.items():
        if phrase not in V.SHAPE_ADJECTIVES and phrase not in V.AMBIGUOUS_SHAPE_WORDS:
            entries.setdefault(phrase, ("shape_noun", shape))
    for phrase in V.NON_SCENE_NOUNS:
        entries.setdefault(phrase, ("nonscene", phrase))
    phrases = tuple(entries)
    return phrases, tuple(entries[p] for p in phrases)


@lru_cache(maxsize=4096)
def encoder_reading(word: str) -> tuple[str, str, float] | None:
    """``(kind, value, cosine)`` of the lexicon entry nearest to ``word`` by sentence embedding,
    when it reaches :data:`ENCODER_MIN_COSINE` and beats every other class by
    :data:`ENCODER_MIN_MARGIN`; else None. Loads the encoder on first use (about a second)."""
    from grounding_service import text_encoder

    phrases, labels = _lexicon_entries()
    with _encoder_lock:
        table = text_encoder.encode(list(phrases))
    vector = text_encoder.encode([word])[0]
    sims = table @ vector
    order = sims.argsort()[::-1]
    best = int(order[0])
    label = labels[best]

    def reading_class(lab: tuple[str, str]) -> tuple[str, str]:
        return ("nonscene", "") if lab[0] == "nonscene" else lab  # every non-scene noun: "not in the scene"

    rival = next(
        (float(sims[j]) for j in order[1:] if reading_class(labels[int(j)]) != reading_class(label)), -1.0
    )
    score = float(sims[best])
    if score < ENCODER_MIN_COSINE or score - rival < ENCODER_MIN_MARGIN:
        return None
    return label[0], label[1], score


def _unknown_nouns(group: list[_Item]) -> list[int]:
    """Indices of words in a noun slot that the lexicon does not know ("the yellow gunboat")."""
    out = []
    for i, it in enumerate(group):
        if (
            it.kind != "other"
            or it.surface in V.FUNCTION_WORDS
            or not it.surface.isalpha()
            or len(it.surface) < 3
        ):
            continue
        if it.surface.endswith("ly") or it.surface in _known_non_nouns():
            continue
        prev = group[i - 1] if i else None
        if prev is not None and (prev.kind in _MODIFIER_KINDS or prev.kind == "other"):
            out.append(i)
    return out


@lru_cache(maxsize=1)
def _known_non_nouns() -> frozenset[str]:
    """Known words that never head a noun phrase (sizes, shades, attributes, cue words)."""
    words: set[str] = (
        set(V.SIZE_WORDS) | set(V.COLOUR_SHADES) | set(V.ATTRIBUTE_WORDS) | set(V.COLOUR_SUFFIXES)
    )
    for cue in (*V.NEGATION_CUES, *V.RELATION_CUES, *V.CLAUSE_BREAKS, *V.RELATION_WORDS):
        words.update(cue.split())
    return frozenset(words)


def _resolve_unknown(group: list[_Item]) -> list[_Item] | None:
    """The group with its unknown head noun replaced by the encoder's reading, or None."""
    for i in reversed(_unknown_nouns(group)):
        reading = encoder_reading(group[i].surface)
        if reading is None:
            continue
        kind, value, _ = reading
        item = _Item(kind, value, group[i].surface)
        return [*group[:i], item, *group[i + 1 :]]
    return None


# --------------------------------------------------------------------------- public API
def _items(text: str, open_vocabulary: bool) -> list[_Item]:
    tokens = _expand_hyphens(_tokens(_normalise(text)))
    if open_vocabulary:
        tokens = _correct(tokens)
    return _match(tokens)


@lru_cache(maxsize=PARSE_CACHE_SIZE)
def parse_phrase(text: str) -> TargetSpec:
    """Parse a short prompt phrase ("yellow boat", "floating magenta object") without scope handling.

    Closed vocabulary: no typo correction and no sentence encoder (prompt phrases are the
    vocabulary's own words). Never raises: unknown words leave ``category``/``colour`` None.
    """
    items = _items(text or "", open_vocabulary=False)
    items = [it for it in items if it.kind not in ("neg", "conj", "punct", "break", "rel", "relcue", "own")]
    if not items:
        return TargetSpec(text=text or "")
    return _spec_from_group(text, items)


def parse_description(text: str) -> TargetSpec:
    """Parse an operator's description into the target spec, with its negated objects.

    Args:
        text: Free-form English, e.g. "Move toward the yellow vessel, not the magenta point."

    Returns:
        The target spec; ``negated`` holds excluded/contrasted objects, ``relations`` the spatial
        relations to other objects. A description with no known word yields an empty spec
        (``is_empty``), which grounds to no target.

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


def _has_noun(group: list[_Item]) -> bool:
    return any(it.kind in _NOUN_KINDS for it in group)


def _has_content(group: list[_Item]) -> bool:
    return any(it.kind in ("colour", "size", "shape", "shape_noun") for it in group)


def _only_surroundings(group: list[_Item]) -> bool:
    nouns = [it for it in group if it.kind in _NOUN_KINDS]
    return bool(nouns) and all(it.kind == "nonscene" and it.value in V.SURROUNDINGS for it in nouns)


def _pick_head(groups: list[list[_Item]]) -> list[_Item]:
    """The target's noun phrase: the first with a known noun (the surroundings, "across the water",
    only when nothing else is named); an unknown noun the encoder resolves counts where it stands;
    else the first group with a colour, size or shape."""
    figures = [g for g in groups if not _only_surroundings(g)]
    if any(_has_noun(g) or _has_content(g) or _unknown_nouns(g) for g in figures):
        groups = figures
    for i, g in enumerate(groups):
        if _has_noun(g) and _generic_only(g):
            later = next((h for h in groups[i + 1 :] if _has_noun(h) and not _generic_only(h)), None)
            if later is not None:  # "the one in the middle, the magenta ball": the noun comes later
                return later + [it for it in g if it.kind in ("colour", "size", "attribute", "shape")]
            return g
        if _has_noun(g):
            return g
        if _unknown_nouns(g):
            resolved = _resolve_unknown(g)
            if resolved is not None:
                return resolved
    with_content = [g for g in groups if _has_content(g)]
    return with_content[0] if with_content else []


_OWN_RELATION_ATTRIBUTE = {
    "nearest_to": "nearest",
    "near": "nearest",
    "farthest_from": "farthest",
    "in_front_of": "centre",
    "left_of": "left",
    "right_of": "right",
}


@lru_cache(maxsize=PARSE_CACHE_SIZE)
def _parse_valid(text: str) -> TargetSpec:
    """Parse a validated description (cached: a vehicle repeats its description every refresh)."""
    scopes = _scopes(_items(text, open_vocabulary=True))
    groups = [g for g in _groups(scopes.positive) if not _is_own_group(g)]
    if not any(_has_noun(g) or _has_content(g) for g in groups) and scopes.relations:
        # "bring us alongside the red tug", "get ownship next to the ball": with no other object
        # named, the reference of the relation is where to go
        groups = [g for g in _groups(scopes.relations[0][1]) if not _is_own_group(g)] + groups
        scopes.relations = scopes.relations[1:]
    head_group = _pick_head(groups)
    target = _spec_from_group(text, head_group) if head_group else TargetSpec(text=text)
    # Attributes stated elsewhere in the positive scope still describe the target, and so do
    # the modifiers of an apposition without a noun of its own ("the green buoy, the big one").
    extra_attr = [it.value for g in groups if g is not head_group for it in g if it.kind == "attribute"]
    if extra_attr:
        target = replace(target, attributes=tuple(dict.fromkeys((*target.attributes, *extra_attr))))
    for g in groups:
        if g is head_group or not _generic_only(g) or head_group is g:
            continue
        extra = _spec_from_group(text, g)
        target = replace(
            target,
            size=target.size or extra.size,
            superlative=target.superlative or (target.size is None and extra.superlative),
            colour=target.colour or extra.colour,
            shape=target.shape or extra.shape,
        )

    negated: list[TargetSpec] = []
    anaphors: list[TargetSpec] = []  # "the small one": negated objects without a noun of their own
    for scope in scopes.negated:
        for group in _groups(scope):
            if _is_own_group(group):
                continue
            spec = _spec_from_group(" ".join(it.surface for it in group), group)
            if not spec.is_empty or spec.noun:
                negated.append(spec)
                if _generic_only(group):
                    anaphors.append(spec)
    if target.category is None and target.noun is None:
        for neg in negated:  # "avoid the small green buoys and reach the big one"
            if neg.category is not None:
                anaphor = _generic_only(head_group)
                target = replace(
                    target,
                    category=neg.category,
                    parent=neg.parent,
                    colour=target.colour or (neg.colour if anaphor else None),
                    shape=target.shape or (neg.shape if anaphor else None),
                )
                break
    anaphoric = [any(n is a for a in anaphors) for n in negated]
    negated = [_inherit(n, target) for n in negated]

    relations: list[Relation] = []
    attributes = list(target.attributes)
    for kind, scope in scopes.relations:
        ref_groups = _groups(scope)
        if not ref_groups:
            continue
        if any(_is_own_group(g) or any(it.kind == "own" for it in g) for g in ref_groups):
            relations.append(Relation(kind, None, own_vehicle=True))
            if kind in _OWN_RELATION_ATTRIBUTE:
                attributes.append(_OWN_RELATION_ATTRIBUTE[kind])
            continue
        for g in ref_groups:
            ref = _spec_from_group(" ".join(it.surface for it in g), g)
            if ref.head or not ref.is_empty or ref.noun:  # "behind the gate": kept, even unknown
                relations.append(Relation(kind, _inherit(ref, target)))
    target = replace(target, attributes=tuple(dict.fromkeys(attributes)), relations=tuple(relations))
    target = _size_from_contrast(target, [n for n, a in zip(negated, anaphoric, strict=True) if a])
    return replace(target, negated=tuple(negated))


def _size_from_contrast(target: TargetSpec, negated: list[TargetSpec]) -> TargetSpec:
    """ "instead of the small one" without a size word of its own means the large one (``negated``:
    the negated objects named by "one"/"ones" or a size alone)."""
    if target.size is not None:
        return target
    for neg in negated:
        same = neg.category == target.category and (neg.colour in (None, target.colour))
        if neg.size is not None and same:
            opposite: _Size = "large" if neg.size == "small" else "small"
            return replace(target, size=opposite, superlative=True)
    return target
