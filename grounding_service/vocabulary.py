"""The grounding vocabulary: scene categories, colour classes and the English words that name them.

This module is the one home of every word list the parser and the prompt builder use. Words are
lower-case; multi-word entries are matched longest-first by :mod:`grounding_service.parse`.
"""

from __future__ import annotations

from typing import Final

# fmt: off
# --------------------------------------------------------------------------- scene vocabulary
#: Object categories of the harbour scene (``sim_service`` uses the same snake_case names).
CATEGORIES: Final[tuple[str, ...]] = (
    "buoy", "floating_marker", "cylinder_marker", "safe_water_mark",
    "patrol_boat", "tugboat", "container_ship", "cargo_ship", "tanker",
)
#: Parent categories: a description may name only the parent ("the yellow vessel").
PARENT_CATEGORIES: Final[tuple[str, ...]] = ("vessel", "marker")
#: category -> parent category.
PARENTS: Final[dict[str, str]] = {
    "buoy": "marker", "floating_marker": "marker", "cylinder_marker": "marker", "safe_water_mark": "marker",
    "patrol_boat": "vessel", "tugboat": "vessel", "container_ship": "vessel", "cargo_ship": "vessel",
    "tanker": "vessel",
}
#: Colour classes a scene object can have.
COLOUR_CLASSES: Final[tuple[str, ...]] = (
    "magenta", "red", "green", "yellow", "white", "black", "blue", "orange", "grey",
)


def children(parent: str) -> tuple[str, ...]:
    """Scene categories whose parent is ``parent`` (``"vessel"`` -> the five vessel types)."""
    return tuple(c for c in CATEGORIES if PARENTS[c] == parent)


def category_matches(candidate: str | None, wanted: str | None) -> bool:
    """True when a ``candidate`` category satisfies a ``wanted`` category or parent (None = anything)."""
    if wanted is None:
        return True
    if candidate is None:
        return False
    return candidate == wanted or PARENTS.get(candidate) == wanted


# --------------------------------------------------------------------------- colour words
#: Colour name -> colour class. Covers common English colour names well beyond the class names.
COLOUR_NAMES: Final[dict[str, str]] = {
    # magenta family
    **dict.fromkeys(
        (
            "magenta", "fuchsia", "fuschia", "pink", "purple", "violet", "mauve", "lilac", "cerise",
            "orchid", "plum", "lavender", "rose", "raspberry", "amethyst", "hot pink", "neon pink",
            "shocking pink", "bubblegum", "heliotrope", "puce",
        ),
        "magenta",
    ),
    # red family
    **dict.fromkeys(
        (
            "red", "crimson", "scarlet", "maroon", "ruby", "cherry", "vermilion", "vermillion", "burgundy",
            "carmine", "cardinal", "claret", "wine", "blood red", "brick", "brick red", "garnet", "oxblood",
        ),
        "red",
    ),
    # green family
    **dict.fromkeys(
        (
            "green", "emerald", "lime", "olive", "jade", "forest", "forest green", "mint", "chartreuse",
            "sage", "kelly green", "bottle green", "pea green", "moss", "moss green", "viridian",
            "malachite", "pistachio", "avocado", "shamrock",
        ),
        "green",
    ),
    # yellow family
    **dict.fromkeys(
        (
            "yellow", "amber", "gold", "golden", "lemon", "canary", "mustard", "saffron", "banana",
            "butter", "daffodil", "sunflower", "citrine", "flaxen", "maize", "straw", "honey",
        ),
        "yellow",
    ),
    # orange family
    **dict.fromkeys(
        (
            "orange", "tangerine", "apricot", "coral", "peach", "salmon", "rust", "copper", "pumpkin",
            "carrot", "ochre", "ocher", "persimmon", "mandarin", "safety orange", "international orange",
        ),
        "orange",
    ),
    # blue family
    **dict.fromkeys(
        (
            "blue", "navy", "navy blue", "azure", "cobalt", "cyan", "sapphire", "indigo", "turquoise",
            "cerulean", "sky blue", "royal blue", "teal", "aqua", "ultramarine", "denim", "cornflower",
            "periwinkle", "prussian blue", "steel blue", "baby blue", "powder blue", "midnight blue",
        ),
        "blue",
    ),
    # white family
    **dict.fromkeys(
        (
            "white", "ivory", "cream", "snow", "snowy", "pearl", "alabaster", "chalk", "milky", "off white",
            "eggshell", "bone",
        ),
        "white",
    ),
    # black family
    **dict.fromkeys(
        ("black", "jet", "jet black", "ebony", "onyx", "coal", "pitch black", "inky", "sable"),
        "black",
    ),
    # grey family
    **dict.fromkeys(
        (
            "grey", "gray", "silver", "silvery", "slate", "ash", "gunmetal", "charcoal", "pewter",
            "graphite", "battleship grey", "battleship gray", "smoke", "smoky", "dove grey", "taupe",
        ),
        "grey",
    ),
}
#: Words that intensify or shade a following colour word without changing its class.
COLOUR_SHADES: Final[frozenset[str]] = frozenset(
    (
        "light", "dark", "pale", "deep", "hot", "neon", "vivid", "bright", "dull", "pastel", "dusky",
        "rich", "faded", "fluorescent", "electric", "brilliant", "strong", "soft", "muted", "intense",
    )
)
#: Colour classes named by a two-colour compound ("pink-purple", "yellow-orange").
#: Compounds not listed take the class of their last (head) colour, as in "bluish green".
COLOUR_BLENDS: Final[dict[frozenset[str], str]] = {
    frozenset(("magenta", "red")): "magenta",  # "purple-red", "red-violet", "pink-red"
    frozenset(("magenta", "blue")): "magenta",  # "blue-violet", "purple-blue"
    frozenset(("yellow", "orange")): "orange",  # "yellow-orange", "orange-yellow"
    frozenset(("yellow", "green")): "green",  # "yellow-green", "lime-green"
    frozenset(("blue", "green")): "blue",  # "blue-green" (teal)
    frozenset(("red", "orange")): "orange",  # "red-orange"
    frozenset(("white", "grey")): "white",  # "off-white grey"
    frozenset(("black", "grey")): "grey",  # "dark grey-black"
}
#: ``-ish`` colour adjectives ("reddish") whose stem is not a plain colour word.
COLOUR_ISH: Final[dict[str, str]] = {
    "reddish": "red", "greenish": "green", "yellowish": "yellow", "bluish": "blue", "blueish": "blue",
    "pinkish": "magenta", "purplish": "magenta", "purpley": "magenta", "orangish": "orange",
    "orangey": "orange", "orangy": "orange", "greyish": "grey", "grayish": "grey", "whitish": "white",
    "blackish": "black", "violetish": "magenta",
}

# --------------------------------------------------------------------------- category words
_FLOATING_MARKER_WORDS = (
    "floating marker", "floating ball", "floating sphere", "floating orb", "floating globe",
    "ball", "sphere", "orb", "globe", "float", "floater", "bobber", "point", "target point",
    "point marker", "marker point", "ball marker", "marker ball", "sphere marker", "spherical marker",
    "round marker", "marker float", "mooring ball", "ball buoy", "spherical buoy", "sphere buoy",
    "round buoy", "floating point", "floating target", "marker sphere",
)
_CYLINDER_MARKER_WORDS = (
    "cylinder marker", "cylindrical marker", "cylinder", "cylinders", "drum", "barrel", "canister",
    "column marker", "tube marker", "upright cylinder", "cylinder float", "cylindrical float",
    "post marker", "spar", "spar marker",
)
_BUOY_WORDS = (
    "buoy", "navigation buoy", "channel buoy", "lateral buoy", "lateral mark", "lateral marker",
    "can buoy", "cone buoy", "conical buoy", "nun buoy", "pillar buoy", "nav buoy", "channel marker",
    "channel mark", "beacon", "navigation beacon", "marker buoy", "port buoy", "starboard buoy",
    "port hand buoy", "starboard hand buoy", "buoyage",
)
_SAFE_WATER_WORDS = (
    "safe water mark", "safe water marker", "safe water buoy", "safewater mark", "fairway buoy",
    "fairway mark", "fairway marker", "mid channel mark", "mid channel buoy", "midchannel buoy",
    "landfall buoy", "landfall mark", "striped buoy", "striped marker", "striped pillar",
)
_PATROL_BOAT_WORDS = (
    "patrol boat", "patrol vessel", "patrol craft", "patrol ship", "patrol launch", "patrol cutter",
    "police boat", "police launch", "police vessel", "coast guard boat", "coastguard boat",
    "coast guard vessel", "coastguard vessel", "coast guard cutter", "coastguard", "coast guard",
    "cutter", "patroller", "guard boat", "harbour patrol", "harbor patrol", "pilot boat",
    "speedboat", "speed boat", "motorboat", "motor boat", "powerboat", "power boat", "rib",
    "rigid inflatable", "interceptor",
)
_TUGBOAT_WORDS = (
    "tugboat", "tug", "tug boat", "towboat", "tow boat", "tugs", "harbour tug", "harbor tug",
    "pusher", "pusher tug", "tow vessel", "towing vessel", "tug vessel", "tug ship",
)
_CONTAINER_SHIP_WORDS = (
    "container ship", "container vessel", "containership", "container carrier", "container boat",
    "box ship", "boxship", "feeder ship", "feeder vessel", "container freighter", "container cargo ship",
)
_CARGO_SHIP_WORDS = (
    "cargo ship", "cargo vessel", "cargo boat", "freighter", "bulk carrier", "bulker",
    "general cargo ship", "general cargo vessel", "merchant ship", "merchant vessel", "cargo carrier",
    "bulk ship", "coaster", "cargo",
)
_TANKER_WORDS = (
    "tanker", "oil tanker", "tanker ship", "tank ship", "tank vessel", "chemical tanker",
    "product tanker", "oiler", "gas carrier", "lng carrier", "oil carrier", "tanker vessel",
)
_VESSEL_WORDS = (
    "vessel", "boat", "ship", "craft", "watercraft", "launch", "hull", "vessels", "seacraft",
    "maritime vessel", "surface vessel",
)
_MARKER_WORDS = (
    "marker", "mark", "navigation marker", "navigation mark", "navigation aid", "aid to navigation",
    "nav aid", "seamark", "sea mark", "nav marker", "nav mark", "target marker", "floating object",
)

#: Word or phrase -> scene category or parent category. Matched longest phrase first.
CATEGORY_SYNONYMS: Final[dict[str, str]] = {
    **dict.fromkeys(_MARKER_WORDS, "marker"),
    **dict.fromkeys(_VESSEL_WORDS, "vessel"),
    **dict.fromkeys(_FLOATING_MARKER_WORDS, "floating_marker"),
    **dict.fromkeys(_CYLINDER_MARKER_WORDS, "cylinder_marker"),
    **dict.fromkeys(_BUOY_WORDS, "buoy"),
    **dict.fromkeys(_SAFE_WATER_WORDS, "safe_water_mark"),
    **dict.fromkeys(_PATROL_BOAT_WORDS, "patrol_boat"),
    **dict.fromkeys(_TUGBOAT_WORDS, "tugboat"),
    **dict.fromkeys(_CONTAINER_SHIP_WORDS, "container_ship"),
    **dict.fromkeys(_CARGO_SHIP_WORDS, "cargo_ship"),
    **dict.fromkeys(_TANKER_WORDS, "tanker"),
    # the category names themselves, spelled with spaces
    **{c.replace("_", " "): c for c in CATEGORIES},
}
#: Canonical English noun phrase of each category (used to build prompts).
CATEGORY_NOUNS: Final[dict[str, str]] = {
    "buoy": "buoy", "floating_marker": "floating marker", "cylinder_marker": "cylinder marker",
    "safe_water_mark": "safe water mark", "patrol_boat": "patrol boat", "tugboat": "tugboat",
    "container_ship": "container ship", "cargo_ship": "cargo ship", "tanker": "tanker",
    "vessel": "vessel", "marker": "marker",
}
#: Nouns for objects that exist in harbours but are not scene categories: naming one as the target
#: must not ground a scene object ("go to the lighthouse").
NON_SCENE_NOUNS: Final[frozenset[str]] = frozenset(
    (
        "ferry", "yacht", "sailboat", "sailing boat", "kayak", "canoe", "dinghy", "rowboat", "raft",
        "submarine", "jet ski", "jetski", "lighthouse", "pier", "dock", "quay", "jetty", "wharf", "berth",
        "breakwater", "bridge", "crane", "warehouse", "building", "house", "tower", "tree", "island",
        "rock", "shore", "beach", "land", "bird", "seagull", "gull", "person", "swimmer", "car", "truck",
        "plane", "helicopter", "flag", "cone", "pyramid", "cube", "box", "crate", "container", "net",
        "rope", "anchor", "duck", "whale", "dolphin", "fish", "seal", "log", "wave", "waves", "cloud",
        "sun", "moon", "pole", "pillar", "wall", "fence", "dog", "cat", "horse", "cow", "elephant", "table",
        "chair", "bottle", "cup", "apple", "banana boat",
    )
)
#: Generic nouns that carry no category ("the magenta one", "that object").
GENERIC_NOUNS: Final[frozenset[str]] = frozenset(
    (
        "one", "ones", "object", "objects", "thing", "things", "item", "items", "target", "targets", "goal",
        "destination", "it", "shape", "body", "entity",
    )
)

# --------------------------------------------------------------------------- harbour distractors
#: The predefined harbour distractor vocabulary V_harbour (paper 3.2.1): non-target vessels, harbour
#: structures, water regions, irrelevant markers and buoy classes. The prompt builder adds each scene
#: category with other colours and drops target-compatible terms.
HARBOUR_DISTRACTORS: Final[tuple[str, ...]] = (
    "vessel", "ship", "boat", "pier", "dock", "quay", "breakwater", "land structure", "wave region",
    "water surface", "sky", "shoreline", "irrelevant marker", "irrelevant buoy", "incompatible buoy class",
    "non-target vessel",
)

# --------------------------------------------------------------------------- size and attributes
#: Size word -> (size class, comparative-or-superlative).
SIZE_WORDS: Final[dict[str, tuple[str, bool]]] = {
    **dict.fromkeys(
        (
            "large", "big", "huge", "giant", "great", "massive", "enormous", "tall", "sizeable", "sizable",
            "bulky", "hefty", "jumbo", "oversized", "high",
        ),
        ("large", False),
    ),
    **dict.fromkeys(("larger", "bigger", "taller", "greater", "huger", "higher"), ("large", True)),
    **dict.fromkeys(("largest", "biggest", "tallest", "greatest", "hugest", "highest"), ("large", True)),
    **dict.fromkeys(
        ("small", "little", "tiny", "mini", "miniature", "short", "minor", "compact", "wee", "petite", "low"),
        ("small", False),
    ),
    **dict.fromkeys(("smaller", "littler", "tinier", "shorter", "lesser", "lower"), ("small", True)),
    **dict.fromkeys(("smallest", "littlest", "tiniest", "shortest", "least", "lowest"), ("small", True)),
}
#: Attribute word -> canonical attribute. Attributes refine prompts and a few resolve spatially.
ATTRIBUTE_WORDS: Final[dict[str, str]] = {
    "bright": "bright", "brightly": "bright", "vivid": "bright", "brilliant": "bright", "shiny": "bright",
    "glowing": "bright", "luminous": "bright", "fluorescent": "bright", "neon": "bright",
    "floating": "floating", "afloat": "floating", "drifting": "floating", "bobbing": "floating",
    "navigation": "navigation", "navigational": "navigation", "nav": "navigation",
    "striped": "striped", "stripy": "striped", "banded": "striped",
    "moored": "moored", "anchored": "moored", "docked": "moored", "stationary": "moored",
    "moving": "moving", "underway": "moving",
    "maritime": "maritime", "marine": "maritime", "harbour": "maritime", "harbor": "maritime",
    "patrol": "patrol", "lateral": "navigation", "channel": "navigation",
    "dark": "dark", "pale": "pale", "light": "pale",
    # spatial qualifiers, resolved among verified candidates
    "left": "left", "leftmost": "left", "right": "right", "rightmost": "right",
    "nearest": "nearest", "closest": "nearest", "nearer": "nearest", "closer": "nearest",
    "farthest": "farthest", "furthest": "farthest", "distant": "farthest", "farther": "farthest",
    "further": "farthest", "central": "centre", "middle": "centre", "center": "centre", "centre": "centre",
}
#: Attributes that select among candidates by position in the image (see verification).
SPATIAL_ATTRIBUTES: Final[frozenset[str]] = frozenset(("left", "right", "nearest", "farthest", "centre"))

# --------------------------------------------------------------------------- context cues
#: Phrases that open a negated/contrasted object ("not the magenta point"). Longest first wins.
NEGATION_CUES: Final[tuple[str, ...]] = (
    "instead of", "rather than", "other than", "apart from", "aside from", "except for", "except",
    "but not", "not", "ignore", "ignoring", "avoid", "avoiding", "excluding", "exclude", "never",
    "don't", "dont", "do not", "stay away from", "away from", "keep clear of", "keep away from",
    "steer clear of", "skip", "skipping", "bypass", "disregard", "disregarding", "unlike",
    "no", "without", "pass by", "go past", "go around", "past",
)
#: Words that close a negated clause and return to the positive one.
CLAUSE_BREAKS: Final[frozenset[str]] = frozenset(
    (
        ",", ";", ".", "!", "?", ":", "and", "but", "then", "so", "instead", "go", "move", "head",
        "navigate", "approach", "reach", "steer", "sail", "proceed", "drive", "travel", "find", "aim",
        "stop", "pick", "choose", "select", "track", "follow", "get", "come", "make", "turn", "continue",
        "take", "bring", "want", "need", "please", "or", "nor",
    )
)
#: Prepositions that end a head noun phrase ("the green buoy near the tanker").
RELATION_WORDS: Final[frozenset[str]] = frozenset(
    (
        "near", "beside", "behind", "by", "next", "close", "with", "between", "in", "on", "at", "from",
        "under", "over", "above", "below", "of", "that", "which", "who", "to", "toward", "towards", "past",
        "around", "alongside", "than",
    )
)
# fmt: on
