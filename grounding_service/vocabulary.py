"""The grounding vocabulary: scene categories, colour classes and the English words that name them.

This module is the one home of every word list the parser and the prompt builder use. Words are
lower-case; multi-word entries are matched longest-first by :mod:`grounding_service.parse`.

Where the words come from (never from the evaluation wordings of ``sim_service/data/tasks.yaml``,
which are test data):

* colours: every name of two published colour-name tables with RGB values, the CSS Color Module
  Level 4 / X11 names and the xkcd colour survey (``data/colour_names.tsv``, generated from
  matplotlib's copies by ``data/build_colour_names.py``), each mapped to a colour class by colour
  distance (:func:`colour_class_of_rgb`: hue in Oklab against the survey's own colour of each basic
  colour term, lightness for the achromatic classes);
* nouns: a small lexicon of maritime nouns from general knowledge (synonyms, hyponyms and
  hypernyms of each scene category, IALA buoy shapes, harbour things that are not scene objects);
  words outside it go to the sentence encoder (:mod:`grounding_service.text_encoder`), see
  :mod:`grounding_service.parse`;
* phrasing: general English function words, negation and relation cues, politeness and filler.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path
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
#: The colour-name table: name -> (r, g, b) in 0..255 (CSS4/X11 and xkcd survey names).
COLOUR_TABLE_PATH: Final[Path] = Path(__file__).resolve().parent / "data" / "colour_names.tsv"


def _read_colour_table() -> dict[str, tuple[int, int, int]]:
    table: dict[str, tuple[int, int, int]] = {}
    for line in COLOUR_TABLE_PATH.read_text(encoding="utf-8").splitlines():
        if not line or line.startswith("#"):
            continue
        name, hex_, _source = line.split("\t")
        table[name] = (int(hex_[1:3], 16), int(hex_[3:5], 16), int(hex_[5:7], 16))
    return table


COLOUR_TABLE: Final[dict[str, tuple[int, int, int]]] = _read_colour_table()


def oklab(rgb: tuple[float, float, float]) -> tuple[float, float, float]:
    """Oklab ``(L, a, b)`` of an sRGB colour in 0..255 (Ottosson 2020; L in 0..1)."""
    lin = [c / 255.0 for c in rgb]
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in lin]
    r, g, b = lin
    lms = (
        0.4122214708 * r + 0.5363325363 * g + 0.0514459929 * b,
        0.2119034982 * r + 0.6806995451 * g + 0.1073969566 * b,
        0.0883024619 * r + 0.2817188376 * g + 0.6299787005 * b,
    )
    l_, m_, s_ = (math.copysign(abs(v) ** (1 / 3), v) for v in lms)
    return (
        0.2104542553 * l_ + 0.7936177850 * m_ - 0.0040720468 * s_,
        1.9779984951 * l_ - 2.4285922050 * m_ + 0.4505937099 * s_,
        0.0259040371 * l_ + 0.7827717662 * m_ - 0.8086757660 * s_,
    )


def _hue(rgb: tuple[float, float, float]) -> float:
    _, a, b = oklab(rgb)
    return math.degrees(math.atan2(b, a)) % 360.0


#: Basic colour terms (Berlin & Kay) whose survey colour is a hue prototype, and the class each
#: stands for. Pink and purple have no class of their own; they lie on either side of magenta.
#: Brown is a dark orange by hue and needs no prototype.
HUE_PROTOTYPE_TERMS: Final[dict[str, str]] = {
    "red": "red", "orange": "orange", "yellow": "yellow", "green": "green", "blue": "blue",
    "magenta": "magenta", "pink": "magenta", "purple": "magenta",
}
#: Oklab chroma below which a colour is achromatic (white, grey or black by lightness).
ACHROMATIC_CHROMA: Final[float] = 0.04
#: Tinted whites (ivory, cream, eggshell): lightness at least this and chroma below the next value.
TINTED_WHITE_LIGHTNESS: Final[float] = 0.95
TINTED_WHITE_CHROMA: Final[float] = 0.09
#: Oklab lightness bounds of the achromatic classes: white above the first, black below the second.
WHITE_LIGHTNESS: Final[float] = 0.87
BLACK_LIGHTNESS: Final[float] = 0.35
_HUE_PROTOTYPES: Final[tuple[tuple[float, str], ...]] = tuple(
    (_hue(COLOUR_TABLE[term]), cls) for term, cls in HUE_PROTOTYPE_TERMS.items()
)


def colour_class_of_rgb(rgb: tuple[float, float, float]) -> str:
    """The colour class nearest to an sRGB colour (0..255).

    Achromatic colours (low Oklab chroma, or very light and faintly tinted) are white, grey or
    black by lightness; any other colour takes the class of the nearest hue prototype.
    """
    lightness, a, b = oklab(rgb)
    chroma = math.hypot(a, b)
    if chroma < ACHROMATIC_CHROMA or (lightness >= TINTED_WHITE_LIGHTNESS and chroma < TINTED_WHITE_CHROMA):
        if lightness >= WHITE_LIGHTNESS:
            return "white"
        return "black" if lightness < BLACK_LIGHTNESS else "grey"
    hue = math.degrees(math.atan2(b, a)) % 360.0
    return min(_HUE_PROTOTYPES, key=lambda p: abs((hue - p[0] + 180.0) % 360.0 - 180.0))[1]


#: Words that intensify or shade a colour word without changing its class ("dark green").
COLOUR_SHADES: Final[frozenset[str]] = frozenset(
    (
        "light", "dark", "pale", "deep", "hot", "neon", "vivid", "bright", "dull", "pastel", "dusky",
        "rich", "faded", "fluorescent", "electric", "brilliant", "strong", "soft", "muted", "intense",
        "very", "medium", "mid", "darker", "lighter", "darkish", "lightish", "dusty", "dirty", "warm",
        "cool", "true", "pure", "vibrant", "saturated", "glossy", "matte", "shiny", "luminous", "bold",
        "washed", "powder", "baby", "burnt", "royal", "shocking",
    )
)
#: Words that make the preceding word a colour ("lime-coloured", "sand coloured", "yellow-hulled").
COLOUR_SUFFIXES: Final[frozenset[str]] = frozenset(
    (
        "coloured", "colored", "colour", "color", "hued", "hue", "tinted", "toned", "tone", "painted",
        "shaded",
    )
)
#: Parts of an object whose colour is the object's colour ("the buoy with a green top",
#: "yellow-hulled"); a part named alone stands for its owner (``None``: any object).
PART_NOUNS: Final[dict[str, str | None]] = {
    "hull": "vessel", "hulls": "vessel", "hulled": "vessel", "deck": "vessel", "decked": "vessel",
    "cabin": "vessel", "wheelhouse": "vessel", "bridge": "vessel", "funnel": "vessel", "funnels": "vessel",
    "superstructure": "vessel", "bow": "vessel", "stern": "vessel", "mast": None, "top": None,
    "topped": None, "topmark": "marker", "body": None, "bodied": None, "side": None, "sided": None,
    "sides": None, "base": None, "stripe": None, "stripes": None, "band": None, "bands": None,
    "paint": None, "paintwork": None, "livery": "vessel", "trim": None, "finish": None,
}
#: Colour-table words whose everyday sense in a harbour description is not a colour ("the sky",
#: "sea", "a dark buoy", "royal navy"): they are colours only before a colour suffix
#: ("sand-coloured") or inside a longer table name ("sky blue", "sea green").
COLOUR_OTHER_SENSES: Final[frozenset[str]] = frozenset(
    (
        "dark", "pale", "light", "royal", "sea", "ocean", "marine", "sky", "ice", "earth", "dirt", "dust",
        "mud", "grass", "leaf", "pine", "stone", "steel", "sand", "desert", "twilight", "dusk", "midnight",
        "velvet", "heather", "iris", "rosa", "barney", "bland", "drab", "tea", "pear", "apple", "berry",
        "blood", "clay", "cement", "leather", "camel", "coffee", "shit", "poo", "poop", "puke", "vomit",
        "snot", "booger", "bile", "diarrhea", "swamp", "mushroom", "petrol", "buff", "fawn", "squash",
        "spruce", "kiwi", "mango", "melon", "pea", "celery", "custard", "strawberry", "watermelon",
        "grapefruit", "tomato", "blueberry", "parchment", "seashell", "thistle", "moccasin", "bisque",
        "cornsilk", "linen", "wheat", "evergreen", "wintergreen", "camo", "bruise", "lipstick", "adobe",
        "algae", "asparagus", "carnation", "dandelion", "lichen", "fern", "seaweed", "cranberry", "cocoa",
        "mocha", "cinnamon", "caramel", "butterscotch", "chocolate", "toupe", "putty", "sandstone",
    )
)


def _table_colour_classes() -> dict[str, str]:
    """Name -> colour class for every table name (multi-word names by their head colour)."""
    single = {n: colour_class_of_rgb(rgb) for n, rgb in COLOUR_TABLE.items() if " " not in n}
    out: dict[str, str] = dict(single)
    for name, rgb in COLOUR_TABLE.items():
        if " " not in name:
            continue
        words = name.split()
        rest = " ".join(w for w in words if w not in COLOUR_SHADES)
        if rest in single and rest != name:
            out[name] = single[rest]  # "dark pink", "light grey": a shade of the head colour
        elif words[-1] in single:
            out[name] = single[words[-1]]  # "olive green", "sky blue": the head colour names the class
        else:
            out[name] = colour_class_of_rgb(rgb)  # "robin's egg": the colour itself
    return out


#: Every colour-table name -> colour class (used after a colour suffix: "sand-coloured").
COLOUR_TABLE_CLASSES: Final[dict[str, str]] = _table_colour_classes()
#: Colour name -> colour class, as read in running text (words with another sense left out).
COLOUR_NAMES: Final[dict[str, str]] = {
    n: c for n, c in COLOUR_TABLE_CLASSES.items() if n not in COLOUR_OTHER_SENSES
}

# --------------------------------------------------------------------------- shapes
#: Shapes of the scene's objects (sim_service's render models): a floating marker is a ball, a
#: cylinder marker an upright drum, a buoy (IALA pillar buoy) a float with a slim pillar and a
#: topmark (cone on the green ones), a safe water mark a striped pillar.
SHAPES: Final[tuple[str, ...]] = ("sphere", "cylinder", "pillar", "cone")
#: Shape word -> shape. Nouns and adjectives; dictionary senses ("point, dot: a small round mark").
SHAPE_WORDS: Final[dict[str, str]] = {
    **dict.fromkeys(
        (
            "sphere", "spheres", "spherical", "spheric", "ball", "balls", "orb", "orbs", "globe", "globes",
            "globular", "round", "rounded", "circular", "roundish", "ball shaped", "ball-shaped", "bauble",
            "bubble", "balloon", "dot", "point", "blob", "pearl", "marble", "beach ball", "disc", "disk",
            "circle",
        ),
        "sphere",
    ),
    **dict.fromkeys(
        (
            "cylinder", "cylinders", "cylindrical", "can", "cans", "tin", "drum", "drums", "barrel",
            "barrels", "canister", "keg", "tube", "tubular", "drum shaped", "can shaped", "barrel shaped",
            "oil drum", "oil barrel",
        ),
        "cylinder",
    ),
    **dict.fromkeys(
        (
            "pillar", "pillars", "spar", "spars", "pole", "poles", "post", "posts", "column", "columns",
            "stake", "pile", "rod", "stick", "tall thin", "totem",
        ),
        "pillar",
    ),
    **dict.fromkeys(
        ("cone", "cones", "conical", "cone shaped", "cone-shaped", "pointed", "pointy", "triangular", "nun"),
        "cone",
    ),
}
#: Shape words that describe rather than name ("a round marker"): they never head a noun phrase.
SHAPE_ADJECTIVES: Final[frozenset[str]] = frozenset(
    (
        "spherical", "spheric", "globular", "round", "rounded", "circular", "roundish", "ball shaped",
        "ball-shaped", "cylindrical", "tubular", "drum shaped", "can shaped", "barrel shaped", "conical",
        "cone shaped", "cone-shaped", "pointed", "pointy", "triangular", "tall thin",
    )
)
#: Shape words that are a shape only in a noun slot (after a determiner or modifier, or before a
#: category noun): "a red can" is a shape, "you can go" is not.
AMBIGUOUS_SHAPE_WORDS: Final[frozenset[str]] = frozenset(
    ("can", "cans", "point", "post", "posts", "tin", "pile", "stick", "round", "circle")
)
#: The scene category a shape stands for when no more specific category is named.
SHAPE_CATEGORY: Final[dict[str, str]] = {
    "sphere": "floating_marker", "cylinder": "cylinder_marker", "pillar": "buoy", "cone": "buoy",
}
#: Shapes each category's model has (for consistency checks).
CATEGORY_SHAPES: Final[dict[str, tuple[str, ...]]] = {
    "floating_marker": ("sphere",), "cylinder_marker": ("cylinder",), "buoy": ("pillar", "cone"),
    "safe_water_mark": ("pillar", "sphere"),
}

# --------------------------------------------------------------------------- category words
_FLOATING_MARKER_WORDS = (
    "floating marker", "float", "floater", "bobber", "marker float", "fishing float", "net float",
    "pickup buoy",
)
_CYLINDER_MARKER_WORDS = ("cylinder marker",)
_BUOY_WORDS = (
    "buoy", "navigation buoy", "channel buoy", "lateral buoy", "lateral mark", "lateral marker",
    "nav buoy", "channel marker", "channel mark", "beacon", "navigation beacon", "marker buoy",
    "port buoy", "starboard buoy", "port hand buoy", "starboard hand buoy", "port mark", "starboard mark",
    "port hand mark", "starboard hand mark", "port marker", "starboard marker", "cardinal mark",
    "cardinal buoy", "special mark", "special buoy", "isolated danger mark", "danger buoy", "bell buoy",
    "whistle buoy", "light buoy", "lighted buoy", "lit buoy", "racon buoy", "gate buoy", "buoyage",
    "mooring buoy",
)
_SAFE_WATER_WORDS = (
    "safe water mark", "safe water marker", "safe water buoy", "safewater mark", "safewater buoy",
    "fairway buoy", "fairway mark", "fairway marker", "mid channel mark", "mid channel buoy",
    "midchannel buoy", "midchannel mark", "landfall buoy", "landfall mark", "centreline mark",
    "centerline mark", "sea buoy",
)
_PATROL_BOAT_WORDS = (
    "patrol boat", "patrol vessel", "patrol craft", "patrol ship", "patrol launch", "patrol cutter",
    "police boat", "police launch", "police vessel", "police craft", "coast guard boat", "coastguard boat",
    "coast guard vessel", "coastguard vessel", "coast guard cutter", "coastguard cutter", "coastguard",
    "coast guard", "cutter", "patroller", "guard boat", "harbour patrol", "harbor patrol",
    "harbour patrol boat", "harbor patrol boat", "pilot boat", "pilot vessel", "pilot launch",
    "speedboat", "speed boat", "motorboat", "motor boat", "powerboat", "power boat", "rib",
    "rigid inflatable", "rigid inflatable boat", "interceptor", "patrol", "customs boat", "customs cutter",
    "border patrol boat", "fast patrol boat", "guard ship", "guard vessel", "security boat", "patrol cruiser",
    "police cruiser", "marine police boat", "launch boat",
)
_TUGBOAT_WORDS = (
    "tugboat", "tug", "tug boat", "towboat", "tow boat", "harbour tug", "harbor tug", "pusher",
    "pusher tug", "tow vessel", "towing vessel", "tug vessel", "tug ship", "tower boat", "towing boat",
    "tractor tug", "ocean tug", "salvage tug", "escort tug", "push boat", "pushboat",
)
_CONTAINER_SHIP_WORDS = (
    "container ship", "container vessel", "containership", "container carrier", "container boat",
    "box ship", "boxship", "feeder ship", "feeder vessel", "container freighter", "container cargo ship",
    "boxboat", "container liner", "feeder",
)
_CARGO_SHIP_WORDS = (
    "cargo ship", "cargo vessel", "cargo boat", "freighter", "bulk carrier", "bulker",
    "general cargo ship", "general cargo vessel", "merchant ship", "merchant vessel", "cargo carrier",
    "bulk ship", "coaster", "cargo", "cargo freighter", "merchantman", "dry cargo ship", "ore carrier",
    "bulk freighter", "cargo liner", "tramp steamer", "tramp ship", "reefer ship", "cargo hauler",
)
_TANKER_WORDS = (
    "tanker", "oil tanker", "tanker ship", "tank ship", "tank vessel", "chemical tanker",
    "product tanker", "oiler", "gas carrier", "lng carrier", "lpg carrier", "oil carrier", "tanker vessel",
    "supertanker", "crude carrier", "crude oil tanker", "fuel tanker", "bunker tanker", "bunkering vessel",
    "petroleum tanker", "lng tanker",
)
_VESSEL_WORDS = (
    "vessel", "boat", "ship", "craft", "watercraft", "launch", "vessels", "seacraft", "maritime vessel",
    "surface vessel", "motor vessel", "steamer", "steamship", "sea vessel", "waterborne vessel",
)
_MARKER_WORDS = (
    "marker", "mark", "navigation marker", "navigation mark", "navigation aid", "aid to navigation",
    "nav aid", "seamark", "sea mark", "nav marker", "nav mark", "target marker", "floating object",
    "waymark", "floating marker object", "day mark", "daymark",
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
#: must not ground a scene object ("go to the lighthouse"). Vessel types the scene does not have
#: belong here too ("the yellow ferry" is not the yellow patrol boat).
NON_SCENE_NOUNS: Final[frozenset[str]] = frozenset(
    (
        # vessels of kinds the scene does not have
        "ferry", "yacht", "sailboat", "sailing boat", "sailing ship", "sailing yacht", "kayak", "canoe",
        "dinghy", "rowboat", "rowing boat", "raft", "liferaft", "life raft", "submarine", "jet ski",
        "jetski", "banana boat", "houseboat", "barge", "trawler", "fishing boat", "fishing vessel",
        "cruise ship", "cruise liner", "ocean liner", "liner", "warship", "frigate", "destroyer",
        "battleship", "aircraft carrier", "corvette", "lifeboat", "catamaran", "schooner", "gondola",
        "hovercraft", "paddle boat", "paddleboat", "pedalo", "canal boat", "narrowboat", "junk",
        "galleon", "pirate ship", "paddle steamer", "punt", "surfboard", "paddleboard", "windsurfer",
        "water taxi", "dredger", "hydrofoil", "icebreaker", "research vessel", "fireboat", "fire boat",
        # harbour structures and surroundings
        "lighthouse", "tower", "pier", "dock", "docks", "quay", "quayside", "jetty", "wharf", "berth",
        "marina",
        "breakwater", "seawall", "sea wall", "harbour wall", "harbor wall", "mole", "groyne", "slipway",
        "pontoon", "bollard", "crane", "gantry", "warehouse", "shed", "terminal", "building", "house",
        "hut", "tree", "island", "rock", "rocks", "reef", "shore", "shoreline", "coast", "coastline",
        "beach", "land", "bank", "cliff", "hill", "mountain", "city", "town", "port", "harbour", "harbor",
        "bay", "channel", "canal", "river", "sea", "ocean", "water", "waters", "waves", "wave", "horizon",
        "sky", "basin", "fairway", "waterway", "estuary", "lagoon", "scene",
        "cloud", "clouds", "sun", "moon", "fog", "mist", "structure", "region", "surface", "wall",
        "fence", "bridge span", "flag", "flagpole", "antenna", "chimney", "silo", "tank farm",
        "storage tank", "shipping container", "container", "containers", "traffic cone",
        # things and creatures
        "bird", "seagull", "gull", "pelican", "person", "people", "man", "woman", "swimmer", "diver",
        "surfer", "car", "truck", "van", "bus", "train", "plane", "aeroplane", "airplane", "helicopter",
        "pyramid", "cube", "box", "crate", "net", "rope", "chain", "anchor", "tyre", "tire", "duck",
        "swan", "whale", "dolphin", "shark", "fish", "seal", "log", "driftwood", "debris", "rubbish",
        "trash", "bottle", "dog", "cat", "horse", "cow", "elephant", "table", "chair", "cup", "apple",
        "umbrella", "tent", "kite",
    )
)
#: The surroundings a vehicle moves through ("across the water", "through the harbour"): never the
#: target while another noun phrase names something; alone they are a non-scene noun.
SURROUNDINGS: Final[frozenset[str]] = frozenset(
    (
        "water", "waters", "sea", "ocean", "harbour", "harbor", "bay", "channel", "basin", "port", "river",
        "canal", "scene", "area", "surface", "waves", "wave", "sky", "horizon", "fog", "mist", "fairway",
        "waterway", "lane", "route", "marina", "estuary", "lagoon", "view", "frame", "image", "picture",
    )
)
#: Generic nouns that carry no category ("the magenta one", "that object").
GENERIC_NOUNS: Final[frozenset[str]] = frozenset(
    (
        "one", "ones", "object", "objects", "thing", "things", "item", "items", "target", "targets", "goal",
        "destination", "it", "shape", "entity", "something", "thingy", "thingamajig", "obstacle", "feature",
        "landmark", "waypoint", "location", "spot", "aim",
    )
)

# --------------------------------------------------------------------------- the own vehicle
#: Words and phrases that refer to the vehicle being steered; never the target.
OWN_VEHICLE_PHRASES: Final[frozenset[str]] = frozenset(
    (
        "us", "me", "we", "ourselves", "myself", "yourself", "ownship", "own ship", "own vessel",
        "own boat", "own craft", "ego", "ego vehicle", "ego vessel", "ego boat", "ego ship", "asv", "usv",
        "our position", "my position", "your position", "our location", "current position",
        "the camera", "the robot", "the drone",
    )
)
#: Possessives and deictics that make a following vessel noun the own vehicle ("our boat",
#: "this vessel", "your hull").
OWN_POSSESSIVES: Final[frozenset[str]] = frozenset(("our", "my", "your", "own", "this", "ours", "mine"))
#: First-person words that, right after a vessel noun, make it the own vehicle ("the boat we're
#: on", "the vessel I am steering").
FIRST_PERSON: Final[frozenset[str]] = frozenset(
    ("i", "we", "i'm", "we're", "im", "were", "i've", "we've", "i'd", "we'd", "i'll", "we'll")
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
            "bulky", "hefty", "jumbo", "oversized", "high", "largish", "biggish", "immense", "vast",
            "gigantic", "colossal", "mighty", "towering", "wide", "broad", "fat", "chunky", "heavy",
        ),
        ("large", False),
    ),
    **dict.fromkeys(
        ("larger", "bigger", "taller", "greater", "huger", "higher", "wider", "broader", "fatter", "heavier"),
        ("large", True),
    ),
    **dict.fromkeys(
        ("largest", "biggest", "tallest", "greatest", "hugest", "highest", "widest", "broadest", "fattest"),
        ("large", True),
    ),
    **dict.fromkeys(
        (
            "small", "little", "tiny", "mini", "miniature", "short", "minor", "compact", "wee", "petite",
            "low", "smallish", "teeny", "itty", "puny", "slim", "slender", "narrow", "thin", "minute",
        ),
        ("small", False),
    ),
    **dict.fromkeys(
        ("smaller", "littler", "tinier", "shorter", "lesser", "lower", "narrower", "thinner", "slimmer"),
        ("small", True),
    ),
    **dict.fromkeys(
        ("smallest", "littlest", "tiniest", "shortest", "least", "lowest", "narrowest", "thinnest"),
        ("small", True),
    ),
}
#: Attribute word -> canonical attribute. Attributes refine prompts and a few resolve spatially.
ATTRIBUTE_WORDS: Final[dict[str, str]] = {
    "bright": "bright", "brightly": "bright", "vivid": "bright", "brilliant": "bright", "shiny": "bright",
    "glowing": "bright", "luminous": "bright", "fluorescent": "bright", "neon": "bright",
    "vibrant": "bright", "bold": "bright", "garish": "bright", "loud": "bright", "eye-catching": "bright",
    "floating": "floating", "afloat": "floating", "drifting": "floating", "bobbing": "floating",
    "navigation": "navigation", "navigational": "navigation", "nav": "navigation",
    "striped": "striped", "stripy": "striped", "banded": "striped", "stripes": "striped",
    "moored": "moored", "anchored": "moored", "docked": "moored", "stationary": "moored",
    "moving": "moving", "underway": "moving", "cruising": "moving", "sailing": "moving",
    "lateral": "navigation", "channel": "navigation",
    "dark": "dark", "pale": "pale", "light": "pale",
    # spatial qualifiers, resolved among verified candidates
    "left": "left", "leftmost": "left", "left-hand": "left", "lefthand": "left",
    "right": "right", "rightmost": "right", "right-hand": "right", "righthand": "right",
    "nearest": "nearest", "closest": "nearest", "nearer": "nearest", "closer": "nearest",
    "near": "nearest", "close": "nearest", "nearby": "nearest",
    "farthest": "farthest", "furthest": "farthest", "distant": "farthest", "farther": "farthest",
    "further": "farthest", "far": "farthest", "remote": "farthest",
    "central": "centre", "middle": "centre", "center": "centre", "centre": "centre",
    "ahead": "centre", "front": "centre",
}
#: Attributes that select among candidates by position in the image (see verification).
SPATIAL_ATTRIBUTES: Final[frozenset[str]] = frozenset(("left", "right", "nearest", "farthest", "centre"))

# --------------------------------------------------------------------------- context cues
#: Phrases that open a negated/contrasted object ("not the magenta point"). Longest first wins.
NEGATION_CUES: Final[tuple[str, ...]] = (
    "instead of", "rather than", "other than", "apart from", "aside from", "except for", "except",
    "excepting", "but not", "not", "ignore", "ignoring", "avoid", "avoiding", "excluding", "exclude",
    "never", "do not", "stay away from", "away from", "keep clear of", "keep away from", "steer clear of",
    "skip", "skipping", "bypass", "disregard", "disregarding", "unlike", "no", "without", "pass by",
    "go past", "go around", "go round", "past", "steer round", "pass", "anything but", "everything but",
    "anything except", "anything other than",
    "leave out", "leaving out", "not including", "save for", "as opposed to", "in place of", "forget",
    "forget about", "neither", "nor", "none of", "dodge", "steer around", "keep off", "stay clear of",
    "don't want", "do not want", "not interested in", "never mind",
)
#: Relation cue -> relation kind. A relation's reference object is kept in the spec, never taken
#: as the target ("the buoy left of the tug").
RELATION_CUES: Final[dict[str, str]] = {
    **dict.fromkeys(
        (
            "left of", "to the left of", "on the left of", "on the left side of", "to the left side of",
            "at the left of", "left side of", "port side of", "to port of", "on the port side of",
        ),
        "left_of",
    ),
    **dict.fromkeys(
        (
            "right of", "to the right of", "on the right of", "on the right side of",
            "to the right side of", "at the right of", "right side of", "starboard side of",
            "to starboard of", "on the starboard side of",
        ),
        "right_of",
    ),
    **dict.fromkeys(("in front of", "ahead of", "forward of", "this side of"), "in_front_of"),
    **dict.fromkeys(
        ("behind", "beyond", "in back of", "at the back of", "further than", "farther than",
         "the far side of", "on the far side of", "on the other side of"),
        "behind",
    ),
    **dict.fromkeys(
        (
            "near", "near to", "nearby", "close to", "close by", "next to", "beside", "alongside",
            "adjacent to", "by the side of", "at the side of", "neighbouring", "neighboring", "moored at",
            "moored by", "moored to", "tied to", "docked at", "in the vicinity of", "not far from",
        ),
        "near",
    ),
    **dict.fromkeys(("between", "in between", "among", "amongst", "amid", "amidst"), "between"),
    **dict.fromkeys(("opposite", "across from", "facing", "opposite to"), "opposite"),
    **dict.fromkeys(("closest to", "nearest to", "nearer to", "closer to"), "nearest_to"),
    **dict.fromkeys(
        ("farthest from", "furthest from", "farther from", "further from", "far from"), "farthest_from"
    ),
    **dict.fromkeys(("above", "on top of", "atop"), "above"),
    **dict.fromkeys(("below", "under", "underneath", "beneath"), "below"),
}
#: Relation cues that are also plain position words: a relation only when a reference follows
#: (an article, a possessive or a word for the own vehicle: "near the tug", "near us"; but "the
#: near buoy" is a position).
RELATION_NEEDS_REFERENCE: Final[frozenset[str]] = frozenset(
    ("near", "nearby", "behind", "beyond", "opposite")
)
#: Words that close a negated clause and return to the positive one.
CLAUSE_BREAKS: Final[frozenset[str]] = frozenset(
    (
        ",", ";", ".", "!", "?", ":", "and", "but", "then", "so", "instead", "go", "move", "head",
        "navigate", "approach", "reach", "steer", "sail", "proceed", "drive", "travel", "find", "aim",
        "stop", "pick", "choose", "select", "track", "follow", "get", "come", "make", "turn", "continue",
        "take", "bring", "want", "need", "please", "or", "nor",
        "locate", "seek", "pursue", "intercept", "visit", "motor", "cruise", "run", "pull", "bear",
        "guide", "going", "heading",
    )
)
#: Prepositions that end a head noun phrase ("the green buoy near the tanker").
RELATION_WORDS: Final[frozenset[str]] = frozenset(
    (
        "near", "beside", "behind", "by", "next", "close", "with", "between", "in", "on", "at", "from",
        "under", "over", "above", "below", "of", "that", "which", "who", "to", "toward", "towards", "past",
        "around", "alongside", "than", "for", "into", "onto", "up", "down", "across", "through", "along",
        "where", "whose", "as", "like", "if", "when", "until", "till", "while",
    )
)
#: Function words, pronouns, common verbs and filler: known English that names no object. The
#: parser never asks the sentence encoder about them, and never corrects them as typos.
FUNCTION_WORDS: Final[frozenset[str]] = frozenset(
    (
        "the", "a", "an", "this", "that", "these", "those", "any", "some", "my", "your", "our", "their",
        "his", "her", "its", "i", "you", "he", "she", "they", "them", "it", "there", "here", "what", "which",
        "who", "whom", "whose", "is", "are", "was", "were", "be", "been", "being", "am", "do", "does", "did",
        "doing", "done", "have", "has", "had", "will", "would", "shall", "should", "can", "could", "may",
        "might", "must", "ought", "please", "pls", "plz", "kindly", "thanks", "thank", "thx", "cheers",
        "ok", "okay", "hey", "hi", "hello", "now", "then", "just", "only", "also", "too", "very", "really",
        "quite", "rather", "so", "such", "all", "both", "each", "every", "either", "other", "another",
        "same", "own", "of", "in", "on", "at", "by", "for", "with", "about", "against", "into", "onto",
        "through", "during", "to", "from", "up", "down", "out", "off", "over", "under", "again", "once",
        "and", "or", "but", "if", "because", "as", "until", "while", "when", "where", "why", "how",
        "go", "goes", "going", "went", "gone", "get", "getting", "got", "move", "moving", "head", "heading",
        "navigate", "navigating", "approach", "approaching", "reach", "reaching", "steer", "steering",
        "sail", "proceed", "drive", "driving", "travel", "find", "locate", "aim", "stop", "stopping",
        "pick", "choose", "select", "track", "follow", "come", "make", "way", "turn", "continue", "take",
        "bring", "want", "wanted", "need", "like", "love", "wish", "would", "let", "lets", "let's", "see",
        "look", "looking", "seek", "search", "pursue", "intercept", "visit", "motor", "cruise", "pull",
        "bear", "park", "pilot", "guide", "set", "course", "bearing", "put", "keep", "stay", "remain",
        "arrive", "arriving", "end", "finish", "final", "finally", "destination", "able", "try", "attempt",
        "manage", "sure", "certain", "think", "believe", "guess", "mean", "know", "say", "said", "tell",
        "ask", "asked", "yes", "yeah", "yep", "right", "alright", "well", "um", "uh", "er", "hmm",
        "actually", "basically", "probably", "maybe", "perhaps", "somewhere", "anywhere", "everywhere",
        "nowhere", "forward", "forwards", "onward", "onwards", "across", "along", "around", "toward",
        "towards", "scene", "view", "image", "picture", "frame", "camera", "screen", "one", "ones",
        "there's", "it's", "that's", "i'd", "i'm", "we're", "you're", "you'd", "we'd", "i'll", "we'll",
        "you'll", "don't", "doesn't", "isn't", "aren't", "won't", "can't", "cannot", "shouldn't",
        "wouldn't", "couldn't", "mate", "sir", "captain", "skipper", "boss", "buddy", "friend", "robot",
        "quickly", "slowly", "carefully", "safely", "gently", "directly", "straight", "immediately",
        "asap", "soon", "fast", "slow", "steady", "careful", "safe", "safely", "exactly", "precisely",
        "approximately", "roughly", "about", "around", "nearly", "almost", "far", "distance", "metres",
        "meters", "yards", "close", "closely", "little", "bit", "lot", "lots", "much", "many", "more",
        "most", "less", "few", "fewer", "enough", "not", "no", "nor", "neither", "never", "nothing",
        "anything", "everything", "someone", "anyone", "everyone", "start", "begin", "again", "time",
        "moment", "instead", "rather", "than", "whichever", "whatever", "wherever", "currently", "seen",
        "visible", "see", "spotted", "appears", "appear", "seems", "looks", "sitting", "sits", "sit",
        "lying", "lies", "standing", "stands", "located", "positioned", "placed", "situated", "floats",
        "water", "surface", "side", "edge", "area", "part", "bit", "hand", "task", "mission", "job",
        "order", "instruction", "command", "objective", "first", "second", "third", "last", "next",
        "new", "old", "different", "particular", "specific", "certain", "obvious", "main", "only",
        "single", "lone", "solitary", "sole", "real", "actual", "exact", "correct", "proper", "right",
        "wrong", "kind", "sort", "type", "sorts", "kinds", "types", "we've", "you've", "i've",
    )
)
# fmt: on


@lru_cache(maxsize=1)
def lexicon_words() -> frozenset[str]:
    """Every single word of the vocabulary above (the typo rule's dictionary)."""
    words: set[str] = set()
    for table in (
        COLOUR_NAMES,
        CATEGORY_SYNONYMS,
        SHAPE_WORDS,
        SIZE_WORDS,
        ATTRIBUTE_WORDS,
        PART_NOUNS,
        RELATION_CUES,
    ):
        for key in table:
            words.update(key.replace("-", " ").split())
    for group in (
        NON_SCENE_NOUNS,
        GENERIC_NOUNS,
        OWN_VEHICLE_PHRASES,
        COLOUR_SHADES,
        COLOUR_SUFFIXES,
        NEGATION_CUES,
        CLAUSE_BREAKS,
        RELATION_WORDS,
        FUNCTION_WORDS,
    ):
        for key in group:
            words.update(key.replace("-", " ").split())
    return frozenset(w for w in words if w.isalpha())
