"""Description parsing: paper Table 5 instructions, held-out paraphrases, colour/category words, bad input."""

from __future__ import annotations

import pytest

from grounding_service import vocabulary as V
from grounding_service.parse import MAX_DESCRIPTION_CHARS, parse_description, parse_phrase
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
    ("The amber tug, please.", "tugboat", "yellow", None),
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
        ("amber", "yellow"),
        ("scarlet", "red"),
        ("lime", "green"),
        ("navy", "blue"),
        ("gray", "grey"),
        ("turquoise", "blue"),
        ("ivory", "white"),
        ("ebony", "black"),
        ("tangerine", "orange"),
        ("pinkish", "magenta"),
    ],
)
def test_colour_table(word: str, colour: str) -> None:
    assert parse_phrase(f"{word} buoy").colour == colour


@pytest.mark.parametrize(
    ("compound", "colour"),
    [
        ("pink-purple", "magenta"),
        ("purple-pink", "magenta"),
        ("yellow-orange", "orange"),
        ("blue-green", "blue"),
        ("dark-green", "green"),
        ("bright-red", "red"),
    ],
)
def test_hyphenated_colour_compounds(compound: str, colour: str) -> None:
    assert parse_phrase(f"the {compound} marker").colour == colour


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
