"""3-D models of the scene objects, built from flat faces (and spheres) in the body frame.

Body frame: x forward (bow), y left (port), z up from the waterline; metres. Each category has a
distinct silhouette, not just a colour: a pillar buoy (float, tapered pillar, topmark) is not a
ball; a tug (fat hull, tall wheelhouse, funnel) is not a patrol boat (long slim hull, low cabin,
mast); a container ship carries coloured container stacks.

A model is a list of parts; every part is convex, so after back-face culling its faces never
overlap in the image and one fill call per colour draws it. Parts are drawn in list order
(bottom to top), except that a vessel's deck parts go before its hull when the camera is below
the deck (the hull then hides their bases).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from sim_service.world import SceneObject, circle_outline, hull_outline

#: Sides of the prisms that approximate round bodies.
ROUND_SIDES = 10
#: Colours of containers, cycled per bay from the ship's id.
CONTAINER_COLOURS = ("red", "blue", "orange", "green", "grey", "white", "yellow")


@dataclass
class Part:
    """One convex piece: faces (k, 3) with outward normals and colour names, or one sphere."""

    faces: list[np.ndarray] = field(default_factory=list)
    normals: list[np.ndarray] = field(default_factory=list)
    colours: list[str] = field(default_factory=list)
    #: Sphere part: (centre (3,), radius) in the body frame, coloured ``colours[0]``.
    sphere: tuple[np.ndarray, float] | None = None
    on_deck: bool = False
    #: Runs of same-coloured consecutive faces are convex solids (bands, whole bodies), so a
    #: small on-screen run may be drawn as its vertices' hull; False: every face stands alone.
    solid: bool = True


@dataclass
class Model:
    parts: list[Part]
    deck_m: float = 0.0  # deck height of vessels (0 for navigation aids)


def prism(
    outline: np.ndarray,
    z0: float,
    z1: float,
    colour: str | list[str],
    top: bool = True,
    bottom: bool = True,
    cap_colour: str | None = None,
    on_deck: bool = False,
    top_outline: np.ndarray | None = None,
) -> Part:
    """A vertical prism (or frustum, with ``top_outline``) over a CCW ``outline`` (N, 2)."""
    upper = outline if top_outline is None else top_outline
    n = len(outline)
    side_colours = [colour] * n if isinstance(colour, str) else list(colour)
    part = Part(on_deck=on_deck)
    for i in range(n):
        j = (i + 1) % n
        quad = np.array(
            [
                [*outline[i], z0],
                [*outline[j], z0],
                [*upper[j], z1],
                [*upper[i], z1],
            ]
        )
        normal = np.cross(quad[1] - quad[0], quad[3] - quad[0])
        if np.linalg.norm(normal) < 1e-12:  # degenerate bottom edge (cone tip at the base)
            normal = np.cross(quad[2] - quad[3], quad[0] - quad[3])
        part.faces.append(quad)
        part.normals.append(normal / np.linalg.norm(normal))
        part.colours.append(side_colours[i])
    cap = cap_colour or side_colours[0]
    if top and len(upper) >= 3 and np.ptp(upper, axis=0).min() > 1e-9:
        part.faces.append(np.column_stack([upper, np.full(n, z1)]))
        part.normals.append(np.array([0.0, 0.0, 1.0]))
        part.colours.append(cap)
    if bottom:
        part.faces.append(np.column_stack([outline[::-1], np.full(n, z0)]))
        part.normals.append(np.array([0.0, 0.0, -1.0]))
        part.colours.append(cap)
    return part


def box(
    x0: float,
    x1: float,
    half_width: float,
    z0: float,
    z1: float,
    colour: str,
    on_deck: bool = True,
    y: float = 0.0,
) -> Part:
    outline = np.array(
        [[x0, y - half_width], [x1, y - half_width], [x1, y + half_width], [x0, y + half_width]]
    )
    return prism(outline, z0, z1, colour, on_deck=on_deck)


def banded_prism(
    outline: np.ndarray,
    levels: list[float],
    colours: list[str],
    on_deck: bool = False,
    top_colour: str | None = None,
) -> Part:
    """A vertical prism whose sides are split into horizontal colour bands (still one convex part).

    ``levels`` are the band boundaries (z, ascending), ``colours`` one per band.
    """
    part = Part(on_deck=on_deck)
    n = len(outline)
    for z0, z1, colour in zip(levels[:-1], levels[1:], colours, strict=True):
        band = prism(outline, z0, z1, colour, top=False, bottom=False)
        part.faces += band.faces
        part.normals += band.normals
        part.colours += band.colours
    part.faces.append(np.column_stack([outline, np.full(n, levels[-1])]))
    part.normals.append(np.array([0.0, 0.0, 1.0]))
    part.colours.append(top_colour or colours[-1])
    return part


def lathe(radii: list[float], heights: list[float], colour: str | list[str]) -> Part:
    """A round body of stacked frusta (radius per height, profile convex), one convex part.

    ``colour`` may be a list of ROUND_SIDES names for vertical stripes.
    """
    part = Part()
    unit = circle_outline(2.0, ROUND_SIDES)
    for (r0, z0), (r1, z1) in zip(
        zip(radii[:-1], heights[:-1], strict=True), zip(radii[1:], heights[1:], strict=True), strict=True
    ):
        ring = prism(unit * r0, z0, z1, colour, top=False, bottom=False, top_outline=unit * max(r1, 1e-4))
        part.faces += ring.faces
        part.normals += ring.normals
        part.colours += ring.colours
    if radii[-1] > 1e-3:
        part.faces.append(np.column_stack([unit * radii[-1], np.full(ROUND_SIDES, heights[-1])]))
        part.normals.append(np.array([0.0, 0.0, 1.0]))
        part.colours.append(colour if isinstance(colour, str) else colour[0])
    return part


def container_block(
    x0: float,
    x1: float,
    half_width: float,
    z0: float,
    z1: float,
    bays: int,
    tiers: int,
    colour_of: list[list[str]],
) -> Part:
    """Container stacks as one convex box whose faces are split into bay x tier cells."""
    part = Part(on_deck=True, solid=False)
    xs = np.linspace(x0, x1, bays + 1)
    zs = np.linspace(z0, z1, tiers + 1)
    for side in (-1.0, 1.0):
        y = side * half_width
        for i in range(bays):
            for k in range(tiers):
                a, b = (xs[i], xs[i + 1]) if side < 0 else (xs[i + 1], xs[i])
                part.faces.append(
                    np.array([[a, y, zs[k]], [b, y, zs[k]], [b, y, zs[k + 1]], [a, y, zs[k + 1]]])
                )
                part.normals.append(np.array([0.0, side, 0.0]))
                part.colours.append(colour_of[i][k])
    for end, x, i in ((1.0, x1, bays - 1), (-1.0, x0, 0)):
        for k in range(tiers):
            a, b = (-half_width, half_width) if end > 0 else (half_width, -half_width)
            part.faces.append(np.array([[x, a, zs[k]], [x, b, zs[k]], [x, b, zs[k + 1]], [x, a, zs[k + 1]]]))
            part.normals.append(np.array([end, 0.0, 0.0]))
            part.colours.append(colour_of[i][k])
    for i in range(bays):
        part.faces.append(
            np.array(
                [
                    [xs[i], -half_width, z1],
                    [xs[i + 1], -half_width, z1],
                    [xs[i + 1], half_width, z1],
                    [xs[i], half_width, z1],
                ]
            )
        )
        part.normals.append(np.array([0.0, 0.0, 1.0]))
        part.colours.append(colour_of[i][-1])
    return part


# --------------------------------------------------------------------------- navigation aids
def _pillar_buoy(d: float, h: float, colour: str) -> list[Part]:
    """IALA pillar buoy: wide float, slim pillar, short mast and a topmark."""
    parts = [
        lathe([0.5 * d, 0.44 * d], [-0.1, 0.22 * h], colour),
        lathe([0.2 * d, 0.14 * d], [0.22 * h, 0.72 * h], colour),
        lathe([0.035 * d + 0.015, 0.035 * d + 0.015], [0.72 * h, 0.8 * h], "black"),
    ]
    if colour == "green":  # IALA starboard-hand: cone topmark
        return [*parts, lathe([0.25 * d, 0.0], [0.8 * h, h], colour)]
    if colour == "yellow":  # special mark: X topmark
        return [
            *parts,
            box(-0.03 * d, 0.03 * d, 0.25 * d, 0.8 * h, h, colour, on_deck=False),
            box(-0.25 * d, 0.25 * d, 0.03 * d, 0.86 * h, 0.94 * h, colour, on_deck=False),
        ]
    return [*parts, lathe([0.2 * d, 0.2 * d], [0.82 * h, h], colour)]  # can topmark


def _safe_water_mark(d: float, h: float) -> list[Part]:
    stripes = ["red" if i % 2 == 0 else "white" for i in range(ROUND_SIDES)]
    return [
        lathe([0.5 * d, 0.42 * d, 0.16 * d], [-0.1, 0.3 * h, h - 0.34 * d], stripes),
        Part(colours=["red"], sphere=(np.array([0.0, 0.0, h - 0.17 * d]), 0.17 * d)),
    ]


def _floating_marker(d: float, h: float, colour: str) -> list[Part]:
    radius = 0.5 * d
    return [Part(colours=[colour], sphere=(np.array([0.0, 0.0, h - radius]), radius))]


def _cylinder_marker(d: float, h: float, colour: str) -> list[Part]:
    ring = circle_outline(d, ROUND_SIDES)
    return [banded_prism(ring, [-0.1, 0.12 * h, h], ["black", colour])]


# --------------------------------------------------------------------------- vessels
def _hull(category: str, length: float, beam: float, deck: float, colour: str, boot: str) -> Part:
    outline = hull_outline(category, length, beam)
    return banded_prism(outline, [-0.2, 0.22 * deck, deck], [boot, colour])


def _house(
    x0: float, x1: float, half_width: float, levels: list[float], colours: list[str], roof: str = "white"
) -> Part:
    outline = np.array([[x0, -half_width], [x1, -half_width], [x1, half_width], [x0, half_width]])
    return banded_prism(outline, levels, colours, on_deck=True, top_colour=roof)


def _patrol_boat(length: float, beam: float, h: float, colour: str) -> Model:
    deck = 0.11 * length
    cabin = "grey" if colour == "white" else "white"
    c1 = deck + 0.075 * length
    mast = -0.05 * length
    parts = [
        _hull("patrol_boat", length, beam, deck, colour, "black"),
        _house(
            -0.2 * length,
            0.12 * length,
            0.31 * beam,
            [deck, c1 - 0.035 * length, c1],
            [cabin, "black"],
            roof=cabin,
        ),  # low cabin with a glazing band
        box(mast - 0.07, mast + 0.07, 0.07, c1, h, "grey"),
        box(mast - 0.05, mast + 0.05, 0.32 * beam, h - 0.25, h - 0.12, "grey"),  # radar bar
    ]
    return Model(parts, deck)


def _tugboat(length: float, beam: float, h: float, colour: str) -> Model:
    deck = 0.13 * length
    house1 = deck + 0.13 * length
    wheel1 = house1 + 0.115 * length
    parts = [
        _hull("tugboat", length, beam, deck, colour, "black"),
        _house(-0.2 * length, 0.2 * length, 0.36 * beam, [deck, house1], ["white"]),
        _house(
            -0.02 * length,
            0.2 * length,
            0.3 * beam,
            [house1, wheel1 - 0.055 * length, wheel1],
            ["white", "black"],
        ),  # tall wheelhouse with wide windows
        _house(
            -0.17 * length,
            -0.07 * length,
            0.12 * beam,
            [house1, h - 0.7, h - 0.2],
            [colour, "black"],
            roof="black",
        ),  # funnel
        box(0.08 * length - 0.06, 0.08 * length + 0.06, 0.06, wheel1, h, "grey"),  # mast
    ]
    return Model(parts, deck)


def _ship_superstructure(length: float, beam: float, deck: float, h: float) -> list[Part]:
    x0, x1 = -0.47 * length, -0.31 * length
    bridge = h - 0.15 * (h - deck)
    return [
        _house(x0, x1, 0.45 * beam, [deck, bridge - 1.2, bridge], ["white", "black"]),
        _house(
            x0 + 0.5, x0 + 0.09 * length, 0.14 * beam, [bridge, h - 0.6, h], ["red", "black"], roof="black"
        ),  # funnel
    ]


def _container_ship(obj: SceneObject) -> Model:
    length, beam, h = obj.size_m, obj.width_m, obj.height_m
    deck = 0.095 * length
    parts = [_hull("container_ship", length, beam, deck, obj.colour, "red")]
    parts += _ship_superstructure(length, beam, deck, h)
    offset = zlib.crc32(obj.id.encode())
    bays, tiers = 6, 3
    palette = [c for c in CONTAINER_COLOURS if c != obj.colour]  # the hull colour stays the ship's
    colours = [[palette[(offset + 3 * i + 5 * k) % len(palette)] for k in range(tiers)] for i in range(bays)]
    top = deck + tiers * (0.12 * (h - deck) + 0.9)
    parts.append(container_block(-0.29 * length, 0.3 * length, 0.43 * beam, deck, top, bays, tiers, colours))
    return Model(parts, deck)


def _cargo_ship(obj: SceneObject) -> Model:
    length, beam, h = obj.size_m, obj.width_m, obj.height_m
    deck = 0.09 * length
    parts = [_hull("cargo_ship", length, beam, deck, obj.colour, "red")]
    parts += _ship_superstructure(length, beam, deck, h)
    for i in range(3):  # hatch covers, and derrick posts between them
        x = -0.24 * length + i * 0.2 * length
        parts.append(box(x, x + 0.15 * length, 0.38 * beam, deck, deck + 0.9, "grey"))
        post = x + 0.17 * length
        parts.append(box(post - 0.35, post + 0.35, 0.35, deck, h - 1.0, "yellow"))
    return Model(parts, deck)


def _tanker(obj: SceneObject) -> Model:
    length, beam, h = obj.size_m, obj.width_m, obj.height_m
    deck = 0.06 * length
    parts = [_hull("tanker", length, beam, deck, obj.colour, "red")]
    parts += _ship_superstructure(length, beam, deck, h)
    parts += [
        box(-0.3 * length, 0.36 * length, 0.08 * beam, deck, deck + 0.8, "grey"),  # pipe rack
        box(-0.04 * length, 0.04 * length, 0.4 * beam, deck, deck + 1.3, "grey"),  # manifold
        box(0.4 * length - 0.15, 0.4 * length + 0.15, 0.15, deck, deck + 0.45 * (h - deck), "white"),
    ]
    return Model(parts, deck)


def build_model(obj: SceneObject) -> Model:
    """The 3-D model of ``obj`` in its body frame."""
    d, h, colour = obj.size_m, obj.height_m, obj.colour
    if obj.category == "buoy":
        return Model(_pillar_buoy(d, h, colour))
    if obj.category == "floating_marker":
        return Model(_floating_marker(d, h, colour))
    if obj.category == "cylinder_marker":
        return Model(_cylinder_marker(d, h, colour))
    if obj.category == "safe_water_mark":
        return Model(_safe_water_mark(d, h))
    if obj.category == "patrol_boat":
        return _patrol_boat(obj.size_m, obj.width_m, h, colour)
    if obj.category == "tugboat":
        return _tugboat(obj.size_m, obj.width_m, h, colour)
    if obj.category == "container_ship":
        return _container_ship(obj)
    if obj.category == "cargo_ship":
        return _cargo_ship(obj)
    if obj.category == "tanker":
        return _tanker(obj)
    raise ValueError(f"no model for category {obj.category!r}")


def sphere_outline(vertices: int = 20) -> np.ndarray:
    """Unit circle (vertices, 2) for drawing projected spheres."""
    angles = np.linspace(0, 2 * math.pi, vertices, endpoint=False)
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)
