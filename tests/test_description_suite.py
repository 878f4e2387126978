"""The public description suite (grounding_service/data/description_suite.yaml): every description
parses to the spec it determines, the own vehicle is never the target, negated objects are excluded,
and an absent object's spec matches no object of the Exp-3 scene.

Prints the pass rate per kind (``pytest -s``); the end-to-end grounding score on scenes is the
grounding benchmark's.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
import yaml

from grounding_service.parse import TargetSpec, parse_description
from grounding_service.vocabulary import category_matches

ROOT = Path(__file__).resolve().parents[1]
SUITE = ROOT / "grounding_service" / "data" / "description_suite.yaml"
KINDS = (
    "colour",
    "category",
    "shape",
    "size",
    "negation",
    "relation",
    "own_vehicle",
    "filler",
    "typo",
    "absent",
)
#: Parse pass rate of the whole suite (issue 12's target for the suite, end to end, is 97 %) and the
#: floor of each kind.
MIN_PASS_RATE = 0.97
MIN_KIND_PASS_RATE = 0.90


def _entries() -> list[dict]:
    return yaml.safe_load(SUITE.read_text(encoding="utf-8"))["descriptions"]


def _scene_objects() -> list[tuple[str, str, str | None]]:
    """(category, colour, size word) of every object of Layout A plus the Exp-3 distractors."""
    data = ROOT / "sim_service" / "data"
    layout = yaml.safe_load((data / "layouts" / "A.yaml").read_text(encoding="utf-8"))
    defaults = yaml.safe_load((data / "appearance.yaml").read_text(encoding="utf-8"))["categories"]
    distractors = yaml.safe_load((data / "distractors.yaml").read_text(encoding="utf-8"))["tasks"]
    objects = list(layout["objects"]) + [d for task in distractors.values() for d in task.values()]
    out = []
    for o in objects:
        base = defaults[o["category"]]["size_m"]
        size = o.get("size_m", base)
        word = "large" if size > base * 1.2 else ("small" if size < base / 1.2 else None)
        out.append((o["category"], o["colour"], word))
    return out


def _matches(spec: TargetSpec, obj: tuple[str, str, str | None]) -> bool:
    category, colour, size = obj
    if spec.noun is not None and spec.category is None:
        return False
    if spec.category is not None and not category_matches(category, spec.category):
        return False
    if spec.colour is not None and spec.colour != colour:
        return False
    # a size word picks among same-kind objects; it never rules a lone object out
    return not spec.is_empty


def _check(entry: dict, scene: list) -> str | None:
    """None when the description parses as expected, else what is wrong."""
    spec = parse_description(entry["text"])
    if entry["expect"] == "none":
        hits = [o for o in scene if _matches(spec, o)]
        return f"matches scene objects {hits[:3]}" if hits else None
    want = entry["expect"]
    got = {"category": spec.category, "colour": spec.colour, "size": spec.size}
    for key in ("category", "colour", "size"):
        if got[key] != want.get(key):
            return f"{key} {got[key]!r} != {want.get(key)!r}"
    if "shape" in want and spec.shape != want["shape"]:
        return f"shape {spec.shape!r} != {want['shape']!r}"
    for excluded in entry.get("not", []):
        if not any(
            category_matches(n.category, excluded.get("category"))
            and excluded.get("colour") in (None, n.colour)
            and excluded.get("size") in (None, n.size)
            for n in spec.negated
        ):
            return f"{excluded} not among negated {[(n.category, n.colour, n.size) for n in spec.negated]}"
    if "relation" in entry and entry["relation"] not in [r.kind for r in spec.relations]:
        return f"relation {entry['relation']} not in {[r.kind for r in spec.relations]}"
    return None


def test_suite_shape_and_size() -> None:
    entries = _entries()
    assert len(entries) >= 300
    kinds = Counter(e["kind"] for e in entries)
    assert set(kinds) == set(KINDS)
    assert all(kinds[k] >= 25 for k in KINDS), kinds
    texts = [e["text"] for e in entries]
    assert len(set(texts)) == len(texts), "duplicate descriptions"


def test_suite_holds_no_table5_wording() -> None:
    tasks = yaml.safe_load((ROOT / "sim_service" / "data" / "tasks.yaml").read_text(encoding="utf-8"))[
        "tasks"
    ]
    table5 = {
        " ".join(s.lower().rstrip(".").split()) for t in tasks.values() for s in t["instructions"].values()
    }
    for e in _entries():
        assert " ".join(e["text"].lower().rstrip(".").split()) not in table5, e["text"]


def test_suite_pass_rate_per_kind() -> None:
    scene = _scene_objects()
    passed: Counter[str] = Counter()
    total: Counter[str] = Counter()
    failures: list[str] = []
    for entry in _entries():
        problem = _check(entry, scene)
        total[entry["kind"]] += 1
        if problem is None:
            passed[entry["kind"]] += 1
        else:
            failures.append(f"[{entry['kind']}] {entry['text']!r}: {problem}")
    lines = [f"{k:12s} {passed[k]:3d}/{total[k]:3d} {passed[k] / total[k]:6.1%}" for k in KINDS]
    print("\ndescription suite, parse pass rate per kind:\n" + "\n".join(lines))
    print(f"all          {sum(passed.values())}/{sum(total.values())}")
    if failures:
        print("failures:\n" + "\n".join(failures))
    low = [k for k in KINDS if passed[k] / total[k] < MIN_KIND_PASS_RATE]
    assert not low, f"kinds below {MIN_KIND_PASS_RATE:.0%}: {low}\n" + "\n".join(failures)
    assert sum(passed.values()) >= MIN_PASS_RATE * sum(total.values()), "\n".join(failures)


@pytest.mark.parametrize("kind", ["own_vehicle"])
def test_own_vehicle_is_never_the_target(kind: str) -> None:
    for e in _entries():
        if e["kind"] == kind:
            spec = parse_description(e["text"])
            assert spec.category not in (None, "vessel") or e["expect"].get("category") == spec.category, e[
                "text"
            ]
