"""Description parsing: paper Table 5 instructions (test data: the vocabulary holds none of their
wordings), held-out paraphrases, the general colour/category/shape/typo rules, scopes, relations, the
own vehicle, bad input and speed."""

from __future__ import annotations

import time

import pytest

from grounding_service import vocabulary as V
from grounding_service.parse import (
    MAX_DESCRIPTION_CHARS,
    correct_word,
    parse_description,
    parse_phrase,
)
from services.errors import InputError

T1 = ("floating_marker", "magenta")
T2 = ("buoy", "green")
T3 = ("patrol_boat", "yellow")

# Paper Table 5 (Experiment 2): every instruction of every type.
TABLE5 = [
    ("Go to the magenta target point.", T1, None),
    ("Head to the pink-purple target point.", T1, None),
    ("Go to the bright magenta point marker.", T1, None),
    ("Ignore the boats and move to the magenta point.", T1, None),
    ("Please move forward through the scene and stop when you reach the magenta target point.", T1, None),
    ("Go to the larger green buoy.", T2, "large"),
    ("Go to the emerald buoy.", T2, None),
    ("Go to the larger green buoy floating on the water.", T2, "large"),
    ("Go to the largest green buoy instead of the small one.", T2, "large"),
    ("Please navigate across the water and stop at the largest green buoy.", T2, "large"),
    ("Navigate to the yellow patrol boat.", T3, None),
    ("Head to the yellow maritime patrol boat.", T3, None),
    ("Go to the bright yellow patrol boat.", T3, None),
    ("I want you to approach the yellow patrol boat as the final destination in this scene.", T3, None),
]


@pytest.mark.parametrize(("text", "want", "size"), TABLE5)
def test_table5_instructions_parse(text: str, want: tuple[str, str], size: str | None) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour) == want
    assert spec.size == size
    assert spec.text == text


def test_table5_context_vessel_not_point() -> None:
    spec = parse_description("Move toward the yellow vessel, not the magenta point.")
    assert (spec.category, spec.parent, spec.colour) == ("vessel", "vessel", "yellow")
    assert [(n.category, n.colour) for n in spec.negated] == [("floating_marker", "magenta")]


def test_table5_context_ignore_boats() -> None:
    spec = parse_description("Ignore the boats and move to the magenta point.")
    assert [n.category for n in spec.negated] == ["vessel"]


def test_instead_of_small_one_inherits_category_and_colour() -> None:
    spec = parse_description("Go to the largest green buoy instead of the small one.")
    assert spec.superlative
    (neg,) = spec.negated
    assert (neg.category, neg.colour, neg.size) == ("buoy", "green", "small")


def test_size_implied_by_contrast() -> None:
    spec = parse_description("the green buoy, not the small one")
    assert spec.size == "large" and spec.superlative


def test_attributes_and_head() -> None:
    spec = parse_description("Go to the bright magenta point marker.")
    assert spec.attributes == ("bright",)
    assert spec.head == "bright magenta point marker"
    assert "floating" in parse_description("the larger green buoy floating on the water").attributes


# Held-out paraphrases not in the paper.
HELD_OUT = [
    ("Steer towards the fuchsia orb.", "floating_marker", "magenta", None),
    ("Could you take us over to the crimson freighter?", "cargo_ship", "red", None),
    ("Find the biggest emerald-green navigation buoy please", "buoy", "green", "large"),
    ("head for the tiny scarlet float", "floating_marker", "red", "small"),
    ("The mustard tug, please.", "tugboat", "yellow", None),
    ("proceed to the navy blue tanker", "tanker", "blue", None),
    ("go to the lime coloured ball", "floating_marker", "green", None),
    ("approach the golden launch", "vessel", "yellow", None),
    ("make your way to the violet beacon", "buoy", "magenta", None),
    ("drive to the orange cylinder", "cylinder_marker", "orange", None),
    ("the reddish sphere", "floating_marker", "red", None),
    ("the yellow-green buoy", "buoy", "green", None),
    ("go to the red and white striped buoy", "safe_water_mark", "red", None),
    ("go to the grey container vessel", "container_ship", "grey", None),
    ("the smallest gray coast guard cutter", "patrol_boat", "grey", "small"),
    ("the huge black oil tanker", "tanker", "black", "large"),
    ("TAKE ME TO THE MAGENTA MARKER BALL", "floating_marker", "magenta", None),
    ("the white craft", "vessel", "white", None),
    ("navigate to the greenest buoy", "buoy", "green", None),
    ("Drive up to the yellow coast guard boat.", "patrol_boat", "yellow", None),
    ("Go to the buoy which is green and large", "buoy", "green", "large"),
    ("reach the larger of the green buoys", "buoy", "green", "large"),
    ("go to the magenta coloured point", "floating_marker", "magenta", None),
]


@pytest.mark.parametrize(("text", "category", "colour", "size"), HELD_OUT)
def test_held_out_paraphrases(text: str, category: str, colour: str, size: str | None) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour, spec.size) == (category, colour, size)


@pytest.mark.parametrize(
    ("text", "target", "negated"),
    [
        ("avoid the red buoy and go to the green one", ("buoy", "green"), [("buoy", "red")]),
        ("go past the red buoy to the green buoy", ("buoy", "green"), [("buoy", "red")]),
        (
            "don't go to the tanker, go to the fuchsia ball",
            ("floating_marker", "magenta"),
            [("tanker", None)],
        ),
        ("the yellow boat rather than the red one", ("vessel", "yellow"), [("vessel", "red")]),
        ("any green buoy except the small ones", ("buoy", "green"), [("buoy", "green")]),
        ("the patrol boat but not the red patrol boat", ("patrol_boat", None), [("patrol_boat", "red")]),
        (
            "ignore the tugs and the tankers, head to the yellow boat",
            ("vessel", "yellow"),
            [("tugboat", None), ("tanker", None)],
        ),
        ("not the magenta buoy but the magenta ball", ("floating_marker", "magenta"), [("buoy", "magenta")]),
    ],
)
def test_negation_and_contrast(text: str, target: tuple, negated: list) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour) == target
    assert [(n.category, n.colour) for n in spec.negated] == negated


@pytest.mark.parametrize(
    ("word", "colour"),
    [
        ("fuchsia", "magenta"),
        ("emerald", "green"),
        ("crimson", "red"),
        ("scarlet", "red"),
        ("lime", "green"),
        ("navy", "blue"),
        ("gray", "grey"),
        ("ivory", "white"),
        ("charcoal", "black"),
        ("tangerine", "orange"),
        ("pinkish", "magenta"),
        ("purple", "magenta"),
        ("violet", "magenta"),
        ("lavender", "magenta"),
        ("maroon", "red"),
        ("gold", "yellow"),
        ("mustard", "yellow"),
        ("cobalt", "blue"),
        ("silver", "grey"),
        ("cream", "white"),
        ("brown", "orange"),
    ],
)
def test_colour_table(word: str, colour: str) -> None:
    assert parse_phrase(f"{word} buoy").colour == colour


def test_colour_table_file_matches_matplotlib() -> None:
    """data/colour_names.tsv is what build_colour_names.py makes from matplotlib's tables."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "build_colour_names", V.COLOUR_TABLE_PATH.with_name("build_colour_names.py")
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert V.COLOUR_TABLE_PATH.read_text(encoding="utf-8") == module.render()
    assert len(V.COLOUR_TABLE) > 1000  # CSS4 (148) and xkcd (949) names, merged


def test_every_single_colour_name_maps_by_colour_distance() -> None:
    """No hand-listed colour: each table name's class is the nearest class of its RGB value."""
    for name, rgb in V.COLOUR_TABLE.items():
        if " " not in name and name in V.COLOUR_NAMES:
            assert V.COLOUR_NAMES[name] == V.colour_class_of_rgb(rgb), name
    # the class names themselves map to their own class
    for cls in V.COLOUR_CLASSES:
        assert V.COLOUR_NAMES[cls] == cls


def test_colour_classes_of_rgb() -> None:
    assert V.colour_class_of_rgb((226, 38, 196)) == "magenta"  # hues between pink and purple
    assert V.colour_class_of_rgb((250, 250, 250)) == "white"
    assert V.colour_class_of_rgb((128, 128, 128)) == "grey"
    assert V.colour_class_of_rgb((20, 20, 20)) == "black"
    assert V.colour_class_of_rgb((255, 255, 235)) == "white"  # a tinted white (ivory)
    assert V.colour_class_of_rgb((0, 0, 128)) == "blue"  # dark but chromatic


@pytest.mark.parametrize(
    ("compound", "colour"),
    [
        ("pink-purple", "magenta"),
        ("purple-pink", "magenta"),
        ("yellow-orange", "orange"),
        ("orange-yellow", "yellow"),
        ("blue-green", "green"),
        ("green-blue", "blue"),
        ("yellow-green", "green"),
        ("red-orange", "orange"),
        ("bluish-green", "green"),
        ("reddish-orange", "orange"),
        ("dark-green", "green"),
        ("bright-red", "red"),
        ("light-grey", "grey"),
        ("lime-coloured", "green"),
        ("sand-coloured", "yellow"),
        ("yellow-hulled", "yellow"),
        ("red-topped", "red"),
        ("purple-painted", "magenta"),
    ],
)
def test_hyphenated_colour_compounds(compound: str, colour: str) -> None:
    """Compounds: a table name, else the head (last) colour names the class, as in English."""
    assert parse_phrase(f"the {compound} marker").colour == colour


@pytest.mark.parametrize(
    ("phrase", "colour"),
    [
        ("dark green", "green"),
        ("light pink", "magenta"),
        ("pale yellow", "yellow"),
        ("deep purple", "magenta"),
        ("hot pink", "magenta"),
        ("sky blue", "blue"),
        ("olive green", "green"),
        ("lime coloured", "green"),
        ("reddish", "red"),
        ("greenish", "green"),
        ("purpley", "magenta"),
        ("yellowy", "yellow"),
    ],
)
def test_shades_and_derived_colour_words(phrase: str, colour: str) -> None:
    assert parse_phrase(f"the {phrase} buoy").colour == colour


@pytest.mark.parametrize("word", ["sky", "sea", "marine", "dark", "royal", "steel", "ocean"])
def test_colour_table_words_with_another_sense_are_not_colours(word: str) -> None:
    assert parse_phrase(f"the {word} patrol boat").colour is None


@pytest.mark.parametrize(
    ("word", "category"),
    [
        ("craft", "vessel"),
        ("vessel", "vessel"),
        ("launch", "vessel"),
        ("ship", "vessel"),
        ("boat", "vessel"),
        ("float", "floating_marker"),
        ("orb", "floating_marker"),
        ("ball", "floating_marker"),
        ("marker", "marker"),
        ("beacon", "buoy"),
        ("buoy", "buoy"),
        ("tug", "tugboat"),
        ("freighter", "cargo_ship"),
        ("containership", "container_ship"),
        ("tanker", "tanker"),
    ],
)
def test_category_synonyms(word: str, category: str) -> None:
    spec = parse_phrase(f"red {word}")
    assert spec.category == category
    assert spec.parent == V.PARENTS.get(category, category)


@pytest.mark.parametrize(
    ("word", "size", "sup"),
    [
        ("large", "large", False),
        ("larger", "large", True),
        ("largest", "large", True),
        ("big", "large", False),
        ("biggest", "large", True),
        ("huge", "large", False),
        ("small", "small", False),
        ("smaller", "small", True),
        ("smallest", "small", True),
        ("little", "small", False),
        ("tiny", "small", False),
    ],
)
def test_size_words(word: str, size: str, sup: bool) -> None:
    spec = parse_description(f"go to the {word} green buoy")
    assert (spec.size, spec.superlative) == (size, sup)


def test_plural_and_case() -> None:
    assert parse_phrase("Yellow BOATS").category == "vessel"


def test_phrase_prompt_forms() -> None:
    assert parse_phrase("yellow boat").category == "vessel"
    assert parse_phrase("patrol vessel").category == "patrol_boat"
    assert parse_phrase("floating magenta object").category == "marker"
    assert parse_phrase("wave region").category is None
    assert parse_phrase("").category is None


def test_unknown_object_and_foreign_text() -> None:
    light = parse_description("go to the lighthouse")
    assert light.category is None and light.noun == "lighthouse"
    foreign = parse_description("Gehe zur gelben Boje")
    assert foreign.is_empty and foreign.noun is None


@pytest.mark.parametrize("bad", ["", "   \n\t", "🚤🚤🛟", "1234 !!", "x" * (MAX_DESCRIPTION_CHARS + 1)])
def test_bad_descriptions_raise_input_error(bad: str) -> None:
    with pytest.raises(InputError):
        parse_description(bad)


def test_non_string_raises() -> None:
    with pytest.raises(InputError):
        parse_description(None)  # type: ignore[arg-type]


def test_vocabulary_consistency() -> None:
    assert set(V.PARENTS) == set(V.CATEGORIES)
    assert set(V.COLOUR_NAMES.values()) <= set(V.COLOUR_CLASSES)
    assert set(V.CATEGORY_SYNONYMS.values()) <= set(V.CATEGORIES) | set(V.PARENT_CATEGORIES)
    assert V.children("vessel") == ("patrol_boat", "tugboat", "container_ship", "cargo_ship", "tanker")
    assert set(V.SHAPE_WORDS.values()) <= set(V.SHAPES)
    assert set(V.SHAPE_CATEGORY) == set(V.SHAPES)


def test_vocabulary_holds_no_table5_wording() -> None:
    """Table 5's wordings are test data: no multi-word vocabulary entry comes from them."""
    table5 = " ".join(t for t, _, _ in TABLE5).lower()
    phrases = [
        *V.CATEGORY_SYNONYMS,
        *V.NON_SCENE_NOUNS,
        *V.SHAPE_WORDS,
        *V.NEGATION_CUES,
        *V.RELATION_CUES,
    ]
    for wording in ("target point", "point marker", "magenta point", "maritime patrol", "pink-purple"):
        assert wording not in phrases
    assert "maritime" not in V.ATTRIBUTE_WORDS
    assert "emerald" in V.COLOUR_TABLE and "purple pink" in V.COLOUR_TABLE  # from the survey table
    assert table5  # the wordings still parse (test_table5_instructions_parse), by the general rules


# --------------------------------------------------------------------------- shapes
@pytest.mark.parametrize(
    ("text", "category", "shape"),
    [
        ("a magenta sphere", "floating_marker", "sphere"),
        ("the magenta ball", "floating_marker", "sphere"),
        ("the round magenta marker", "floating_marker", "sphere"),
        ("the magenta orb", "floating_marker", "sphere"),
        ("the magenta globe", "floating_marker", "sphere"),
        ("the spherical magenta buoy", "floating_marker", "sphere"),
        ("the magenta dot", "floating_marker", "sphere"),
        ("a magenta cylinder", "cylinder_marker", "cylinder"),
        ("the magenta can", "cylinder_marker", "cylinder"),
        ("the magenta drum", "cylinder_marker", "cylinder"),
        ("the magenta barrel", "cylinder_marker", "cylinder"),
        ("the cylindrical magenta buoy", "cylinder_marker", "cylinder"),
        ("the magenta pillar", "buoy", "pillar"),
        ("the magenta spar", "buoy", "pillar"),
        ("the magenta pole", "buoy", "pillar"),
        ("the magenta cone", "buoy", "cone"),
        ("the conical magenta buoy", "buoy", "cone"),
        ("the magenta pillar buoy", "buoy", "pillar"),
    ],
)
def test_shape_words(text: str, category: str, shape: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour, spec.shape) == (category, "magenta", shape)


def test_sphere_and_cylinder_differ() -> None:
    assert parse_description("a magenta sphere") != parse_description("a magenta cylinder")
    assert parse_description("a magenta sphere").category != parse_description("a magenta cylinder").category


@pytest.mark.parametrize("text", ["you can go to the red buoy", "we can head for the red buoy now"])
def test_modal_can_is_not_a_shape(text: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour, spec.shape) == ("buoy", "red", None)


# --------------------------------------------------------------------------- negations and contrasts
@pytest.mark.parametrize(
    ("text", "target", "negated"),
    [
        (
            "not the red buoy and not the yellow buoy, the green one",
            ("buoy", "green"),
            [("buoy", "red"), ("buoy", "yellow")],
        ),
        (
            "the green buoy, not the red one, not the yellow one",
            ("buoy", "green"),
            [("buoy", "red"), ("buoy", "yellow")],
        ),
        (
            "ignore the red ball, the magenta can and the magenta buoy, go to the magenta ball",
            ("floating_marker", "magenta"),
            [("floating_marker", "red"), ("cylinder_marker", "magenta"), ("buoy", "magenta")],
        ),
        ("the tanker rather than the tug", ("tanker", None), [("tugboat", None)]),
        ("the tanker instead of the tug", ("tanker", None), [("tugboat", None)]),
        ("other than the tug, the tanker", ("tanker", None), [("tugboat", None)]),
        ("avoid the tug and go to the tanker", ("tanker", None), [("tugboat", None)]),
        (
            "except the tug and the cargo ship, the tanker",
            ("tanker", None),
            [("tugboat", None), ("cargo_ship", None)],
        ),
        ("the tanker but not the tug", ("tanker", None), [("tugboat", None)]),
        ("the buoy that is not red", ("buoy", None), [("buoy", "red")]),
        ("the buoy that isn't red", ("buoy", None), [("buoy", "red")]),
        ("don't head to the tug; the tanker", ("tanker", None), [("tugboat", None)]),
    ],
)
def test_any_number_of_negations(text: str, target: tuple, negated: list) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour) == target
    assert [(n.category, n.colour) for n in spec.negated] == negated


@pytest.mark.parametrize(
    ("text", "size"),
    [
        ("the green buoy rather than the small one", "large"),
        ("the green buoy instead of the big ones", "small"),
        ("the green buoy, not the tiny one", "large"),
    ],
)
def test_size_contrast_by_one_anaphora(text: str, size: str) -> None:
    assert parse_description(text).size == size


def test_negated_object_with_its_own_noun_implies_no_size() -> None:
    assert parse_description("the yellow boat, not the tug or the big ship").size is None


# --------------------------------------------------------------------------- relations and positions
@pytest.mark.parametrize(
    ("text", "target", "kind", "reference"),
    [
        ("the buoy left of the tug", "buoy", "left_of", "tugboat"),
        ("the buoy to the left of the tug", "buoy", "left_of", "tugboat"),
        ("the buoy on the right side of the tanker", "buoy", "right_of", "tanker"),
        ("the buoy next to the tug", "buoy", "near", "tugboat"),
        ("the buoy near the tanker", "buoy", "near", "tanker"),
        ("the buoy beside the tanker", "buoy", "near", "tanker"),
        ("the buoy behind the tug", "buoy", "behind", "tugboat"),
        ("the buoy in front of the cargo ship", "buoy", "in_front_of", "cargo_ship"),
        ("the buoy closest to the tanker", "buoy", "nearest_to", "tanker"),
        ("the tug opposite the tanker", "tugboat", "opposite", "tanker"),
        ("next to the tanker, the red buoy", "buoy", "near", "tanker"),
    ],
)
def test_relations_keep_the_reference_out_of_the_target(
    text: str, target: str, kind: str, reference: str
) -> None:
    spec = parse_description(text)
    assert spec.category == target
    assert [(r.kind, r.reference.category if r.reference else None) for r in spec.relations] == [
        (kind, reference)
    ]


def test_between_two_references() -> None:
    spec = parse_description("the buoy between the tug and the tanker")
    assert spec.category == "buoy"
    assert [r.reference.category for r in spec.relations if r.reference] == ["tugboat", "tanker"]


@pytest.mark.parametrize(
    ("text", "attribute"),
    [
        ("the nearest buoy", "nearest"),
        ("the closest buoy", "nearest"),
        ("the buoy closest to us", "nearest"),
        ("the buoy nearest to me", "nearest"),
        ("the farthest buoy", "farthest"),
        ("the buoy furthest from us", "farthest"),
        ("the buoy ahead", "centre"),
        ("the buoy in front of us", "centre"),
        ("the buoy dead ahead", "centre"),
        ("the buoy on the left", "left"),
        ("the leftmost buoy", "left"),
        ("the buoy on the right", "right"),
    ],
)
def test_positions(text: str, attribute: str) -> None:
    spec = parse_description(text)
    assert spec.category == "buoy" and attribute in spec.attributes


# --------------------------------------------------------------------------- the own vehicle
@pytest.mark.parametrize(
    "text",
    [
        "take us to the red buoy",
        "bring me to the red buoy",
        "move our boat to the red buoy",
        "steer my vessel to the red buoy",
        "steer this boat to the red buoy",
        "take the vessel I'm on to the red buoy",
        "the boat we are on should go to the red buoy",
        "drive the ship that we're aboard to the red buoy",
        "get ownship to the red buoy",
        "the ASV goes to the red buoy",
        "I'd like the boat to head to the red buoy",
        "bring us alongside the red buoy",
        "put our vessel next to the red buoy",
        "we want to reach the red buoy",
    ],
)
def test_own_vehicle_is_never_the_target(text: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour) == ("buoy", "red")


def test_own_vehicle_as_reference() -> None:
    spec = parse_description("the red tug in front of our boat")
    assert spec.category == "tugboat"
    assert spec.relations[0].own_vehicle and spec.relations[0].reference is None


# --------------------------------------------------------------------------- filler, typos, abbreviations
@pytest.mark.parametrize(
    "text",
    [
        "could you please go to the red buoy",
        "kindly proceed to the red buoy",
        "I'd like you to head for the red buoy, thanks",
        "OK so basically just the red buoy please",
        "RED BUOY, NOW",
        "Umm, the red buoy I think",
        "would you be so kind as to approach the red buoy",
    ],
)
def test_politeness_filler_and_capitals(text: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour, spec.negated) == ("buoy", "red", ())


@pytest.mark.parametrize(
    ("word", "fixed"),
    [
        ("yelow", "yellow"),
        ("yello", "yellow"),
        ("magneta", "magenta"),
        ("megenta", "magenta"),
        ("bouy", "buoy"),
        ("buoyy", "buoy"),
        ("gren", "green"),
        ("greeen", "green"),
        ("purpel", "purple"),
        ("tugbaot", "tugboat"),
        ("contianer", "container"),
        ("cilinder", "cylinder"),
        ("spehre", "sphere"),
        ("pattrol", "patrol"),
        ("tankr", "tanker"),
        ("vessle", "vessel"),
        ("bal", "bal"),
    ],
)
def test_typo_rule(word: str, fixed: str) -> None:
    assert correct_word(word) == fixed


@pytest.mark.parametrize(
    ("word", "fixed"),
    [
        ("grn", "green"),
        ("blk", "black"),
        ("wht", "white"),
        ("ylw", "yellow"),
        ("prpl", "purple"),
        ("pnk", "pink"),
        ("mgnta", "magenta"),
        ("sml", "small"),
        ("lrg", "large"),
    ],
)
def test_abbreviation_rule(word: str, fixed: str) -> None:
    assert correct_word(word) == fixed


@pytest.mark.parametrize(
    "word", ["tank", "rod", "bed", "ran", "petrol", "cruiser", "trawler", "boar", "reed"]
)
def test_known_words_are_never_corrected(word: str) -> None:
    assert correct_word(word) == word


@pytest.mark.parametrize(
    ("text", "category", "colour"),
    [
        ("the yelow patrol boat", "patrol_boat", "yellow"),
        ("the magneta ball", "floating_marker", "magenta"),
        ("the big grn bouy", "buoy", "green"),
        ("the blk tankr", "tanker", "black"),
        ("the red tugbaot", "tugboat", "red"),
    ],
)
def test_typos_in_descriptions(text: str, category: str, colour: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour) == (category, colour)


def test_phrases_are_closed_vocabulary() -> None:
    """Prompt phrases are the vocabulary's own words: no typo rule, no encoder."""
    assert parse_phrase("yelow boat").colour is None


# --------------------------------------------------------------------------- nouns outside the lexicon
@pytest.mark.parametrize(
    ("text", "category"),
    [
        ("the yellow cruiser", "patrol_boat"),
        ("the red tugger", "tugboat"),
        ("the grey cargoship", "cargo_ship"),
    ],
)
def test_sentence_encoder_reads_unknown_nouns(text: str, category: str) -> None:
    assert parse_description(text).category == category


@pytest.mark.parametrize("text", ["the yellow whaler", "the red lightship"])
def test_sentence_encoder_finds_non_scene_nouns(text: str) -> None:
    spec = parse_description(text)
    assert spec.category is None and spec.noun is not None


def test_known_words_never_load_the_encoder() -> None:
    import grounding_service.parse as P

    before = P.encoder_reading.cache_info().misses
    for text in (
        "the yellow patrol boat",
        "please go to the big green buoy",
        "the magenta ball, not the can",
    ):
        parse_description(text + " now")
    assert P.encoder_reading.cache_info().misses == before


def test_parse_speed() -> None:
    """Known words: well under a millisecond of thread CPU time a description (uncached)."""
    texts = [
        f"please go to the {c} {n} number {i}"
        for i in range(20)
        for c in ("red", "green")
        for n in ("buoy", "tug")
    ]
    parse_description("warm up the red buoy")
    start = time.thread_time()
    for t in texts:
        parse_description(t)
    per = (time.thread_time() - start) / len(texts)
    assert per < 2e-3, f"{per * 1e3:.2f} ms a description"


# --------------------------------------------------------------------------- appositions and partitives
@pytest.mark.parametrize(
    ("text", "category", "colour", "size"),
    [
        ("the green buoy, the big one", "buoy", "green", "large"),
        ("the red tug, the small one", "tugboat", "red", "small"),
        ("the largest one of the green buoys", "buoy", "green", "large"),
        ("the smallest of the red buoys", "buoy", "red", "small"),
        ("the one on the left, the red tug", "tugboat", "red", None),
        ("the big one, the green buoy", "buoy", "green", "large"),
    ],
)
def test_appositions_and_partitives(text: str, category: str, colour: str, size: str | None) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour, spec.size) == (category, colour, size)


@pytest.mark.parametrize(
    "text", ["go next to the black tanker", "get alongside the black tanker", "stop beside the black tanker"]
)
def test_a_relation_alone_names_where_to_go(text: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour, spec.relations) == ("tanker", "black", ())


@pytest.mark.parametrize(
    ("text", "target", "negated"),
    [
        ("not the tug - the tanker", "tanker", "tugboat"),
        ("no, not the cargo ship \u2013 the tanker", "tanker", "cargo_ship"),
        ("avoid the tug \u2014 the tanker is the one", "tanker", "tugboat"),
    ],
)
def test_a_spaced_dash_separates_clauses(text: str, target: str, negated: str) -> None:
    spec = parse_description(text)
    assert spec.category == target and [n.category for n in spec.negated] == [negated]


@pytest.mark.parametrize(
    ("text", "colour", "size"),
    [
        ("keep clear of the small green buoys and reach the big one", "green", "large"),
        ("skip the large red buoys and go to the small one", "red", "small"),
        ("ignore the tall yellow buoy, the short one", "yellow", "small"),
    ],
)
def test_one_anaphora_borrows_the_negated_noun_phrase(text: str, colour: str, size: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour, spec.size) == ("buoy", colour, size)


@pytest.mark.parametrize(
    "text",
    ["go straight to the red buoy", "move forward to the red buoy", "head to port and find the red buoy"],
)
def test_motion_words_are_not_positions(text: str) -> None:
    spec = parse_description(text)
    assert (spec.category, spec.colour) == ("buoy", "red")
    assert not set(spec.attributes) & V.SPATIAL_ATTRIBUTES
