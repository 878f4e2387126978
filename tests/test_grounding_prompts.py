"""P+(g) and P-(g) construction: templates, exclusion rules, negated objects, caching."""

from __future__ import annotations

import numpy as np

from grounding_service.parse import parse_description, parse_phrase
from grounding_service.prompts import PromptBuilder, lexical_relation, positive_prompts
from tests.grounding_synth import SynthBackend


class _FixedEmbeddings(SynthBackend):
    """Embeds every text as the same vector except those listed as 'far' (cosine 0 with the rest)."""

    def __init__(self, far: set[str]) -> None:
        super().__init__()
        self.far = far

    def embed_text(self, texts: list[str]) -> np.ndarray:
        self.calls["embed_text"] += 1
        return np.array([[0.0, 1.0] if t in self.far else [1.0, 0.0] for t in texts], np.float32)


def _builder(backend=None, tau=0.9) -> PromptBuilder:
    return PromptBuilder(backend or SynthBackend(), tau_excl=tau)


def test_table1_positive_prompts() -> None:
    assert positive_prompts(parse_description("Magenta Floating Marker"))[:4] == (
        "magenta floating marker",
        "magenta floating ball",
        "floating magenta object",
        "magenta ball marker",
    )
    assert positive_prompts(parse_description("green navigation buoy")) == (
        "green navigation buoy",
        "green buoy",
        "green navigation marker",
    )
    plus = positive_prompts(parse_description("yellow patrol boat"))
    assert plus[0] == "yellow patrol boat" and "yellow boat" in plus and "yellow patrol vessel" in plus


def test_original_wording_comes_first() -> None:
    plus = positive_prompts(parse_description("Head to the pink-purple target point."))
    assert plus[0] == "pink-purple target point" and "magenta floating marker" in plus
    sized = positive_prompts(parse_description("Go to the larger green buoy."))
    assert sized[:2] == ("larger green buoy", "large green buoy")


def test_empty_spec_has_no_prompts() -> None:
    assert positive_prompts(parse_description("Gehe zur gelben Boje")) == ()
    assert positive_prompts(parse_description("go to the lighthouse")) == ("lighthouse",)


def test_negative_prompts_drop_compatible_terms_by_rule() -> None:
    ps = _builder().build(parse_description("green navigation buoy"))
    for dropped in ("buoy", "irrelevant buoy", "irrelevant marker", "green buoy"):
        assert dropped not in ps.negative
    for kept in ("vessel", "ship", "pier", "dock", "wave region", "red buoy", "green floating marker"):
        assert kept in ps.negative
    reasons = dict(ps.excluded)
    assert reasons["buoy"] == "synonym" and reasons["irrelevant marker"] == "parent"


def test_vessel_target_keeps_other_colours_and_drops_parents() -> None:
    ps = _builder().build(parse_description("yellow patrol boat"))
    assert {"vessel", "boat", "ship", "patrol boat"}.isdisjoint(ps.negative)
    assert {"tugboat", "yellow tugboat", "yellow container ship", "red patrol boat", "buoy"} <= set(
        ps.negative
    )


def test_parent_target_drops_every_child_category() -> None:
    ps = _builder().build(parse_description("Move toward the yellow vessel, not the magenta point."))
    assert {"tugboat", "yellow tugboat", "patrol boat", "tanker"}.isdisjoint(ps.negative)
    assert "red vessel" in ps.negative
    assert ps.negative[-1] == "magenta floating marker"  # the instruction's negated object


def test_negated_objects_are_added_but_size_contrast_is_not() -> None:
    ps = _builder().build(parse_description("Ignore the boats and move to the magenta point."))
    assert "vessel" in ps.negative
    sized = _builder().build(parse_description("Go to the largest green buoy instead of the small one."))
    assert "small green buoy" not in sized.negative and "green buoy" not in sized.negative
    explicit = _builder().build(parse_description("the yellow vessel but not the tugboat"))
    assert "tugboat" in explicit.negative  # explicit exclusion beats the parent rule


def test_embedding_rule_drops_only_undecided_terms() -> None:
    # every term embeds identically to the description except 'pier' -> all undecided terms dropped
    backend = _FixedEmbeddings(far={"pier"})
    ps = _builder(backend, tau=0.9).build(parse_description("the magenta floating marker"))
    assert "pier" in ps.negative and "dock" not in ps.negative and "wave region" not in ps.negative
    assert ("dock", "embedding") in ps.excluded
    # lexically incompatible terms survive a high cosine
    assert "red floating marker" in ps.negative and "magenta buoy" in ps.negative


def test_all_excluded_gives_empty_negative_set() -> None:
    backend = _FixedEmbeddings(far=set())
    ps = _builder(backend, tau=0.5).build(parse_description("the object"))
    assert ps.positive == () and ps.negative == ()


def test_lexical_relation() -> None:
    target = parse_description("the magenta floating marker")
    assert lexical_relation(parse_phrase("floating marker"), target) == "synonym"
    assert lexical_relation(parse_phrase("marker"), target) == "parent"
    assert lexical_relation(parse_phrase("red floating marker"), target) == "incompatible"
    assert lexical_relation(parse_phrase("buoy"), target) == "incompatible"
    assert lexical_relation(parse_phrase("pier"), target) is None


def test_prompt_sets_and_text_features_are_cached() -> None:
    backend = SynthBackend()
    builder = PromptBuilder(backend, tau_excl=0.9, cache_size=2)
    spec = parse_description("the red buoy")
    first = builder.build(spec)
    calls = backend.calls["embed_text"]
    assert builder.build(spec) is first and backend.calls["embed_text"] == calls
    builder.build(parse_description("the green buoy"))
    assert backend.calls["embed_text"] == calls + 1  # only the new head/prompts were embedded
    builder.build(parse_description("the blue buoy"))
    assert builder.build(spec) is not first  # evicted from the LRU (size 2)


def test_verification_prompts_are_the_target_equivalent_part_of_p_plus() -> None:
    ps = _builder().build(parse_description("Navigate to the yellow patrol boat."))
    assert "yellow boat" in ps.positive and "yellow boat" not in ps.verification
    assert ps.verification[0] == "yellow patrol boat"
    marker = _builder().build(parse_description("Go to the magenta target point."))
    assert (
        "floating magenta object" in marker.positive and "floating magenta object" not in marker.verification
    )
    parent = _builder().build(parse_description("the yellow vessel"))
    assert parent.verification == parent.positive  # a parent-level target keeps every prompt


def test_every_prompt_keeps_the_named_colour() -> None:
    # Templates without a colour slot ("safe water mark") or with a colour of their own ("red and
    # white striped buoy") must not stand in for a described colour, in any category.
    from grounding_service import vocabulary as V

    for category in V.CATEGORIES:
        noun = V.CATEGORY_NOUNS[category]
        for colour in V.COLOUR_CLASSES:
            spec = parse_description(f"the {colour} {noun}")
            ps = _builder().build(spec)
            assert ps.positive, (colour, noun)
            for phrase in (*ps.positive, *ps.verification):
                assert parse_phrase(phrase).colour == colour, (colour, noun, phrase)
    # without a colour named, the object's own templates stay (detection recall)
    assert "red and white striped buoy" in positive_prompts(parse_description("the safe water buoy"))
