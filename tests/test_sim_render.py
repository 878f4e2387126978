"""The onboard camera renderer: determinism, truth boxes against the id mask, occlusion, shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from shapely.geometry import Point

from sim_service.camera import CameraConfig, PinholeCamera
from sim_service.render import STRUCTURE_ID, Renderer
from sim_service.world import Scene, SceneObject, Structure, build_scene

SMALL = CameraConfig(width=320, height=240)
#: Camera pose used by the hand-built scenes: origin, looking north.
NORTH: tuple[float, float, float] = (0.0, 0.0, math.pi / 2)


def _obj(object_id: str, category: str, colour: str, east: float, north: float, **kw: float) -> SceneObject:
    defaults = {
        "buoy": (1.2, 1.2, 2.6),
        "floating_marker": (1.2, 1.2, 1.0),
        "cylinder_marker": (1.0, 1.0, 1.6),
        "patrol_boat": (10.0, 2.6, 3.8),
        "tugboat": (10.0, 4.8, 6.2),
        "container_ship": (42.0, 8.0, 13.0),
    }[category]
    size, width, height = defaults
    return SceneObject(
        id=object_id,
        category=category,
        colour=colour,
        size_m=kw.get("size_m", size),
        width_m=kw.get("width_m", width),
        height_m=kw.get("height_m", height),
        east_m=east,
        north_m=north,
        heading_rad=kw.get("heading_rad", 0.0),
        standoff_m=3.0,
        role="clutter",
    )


def _scene(objects: list[SceneObject], structures: list[Structure] | None = None, seed: int = 0) -> Scene:
    base = build_scene(1, "A", "none", seed)
    return base.model_copy(
        update={
            "objects": objects,
            "structures": structures or [],
            "target_id": objects[0].id,
            "candidate_ids": [],
        }
    )


def test_same_seed_same_frame_bit_for_bit_and_seeds_differ() -> None:
    scene = build_scene(3, "B", "all", seed=3)
    a, truth_a = Renderer(SMALL).render(scene, scene.start_pose, 1.3)
    b, truth_b = Renderer(SMALL).render(build_scene(3, "B", "all", seed=3), scene.start_pose, 1.3)
    assert a.dtype == np.uint8 and a.shape == (240, 320, 3)
    assert np.array_equal(a, b) and truth_a == truth_b
    other = build_scene(3, "B", "all", seed=4)
    c, _ = Renderer(SMALL).render(other, other.start_pose, 1.3)
    assert not np.array_equal(a, c)


def test_waves_move_but_the_sky_and_static_objects_do_not() -> None:
    scene = build_scene(1, "A", "none", seed=1)
    renderer = Renderer(SMALL)
    a, truth_a = renderer.render(scene, scene.start_pose, 0.0)
    b, truth_b = renderer.render(scene, scene.start_pose, 1.0)
    horizon = math.ceil(renderer.camera.horizon_v)
    mask = np.maximum(
        renderer.id_mask(scene, scene.start_pose, 0.0), renderer.id_mask(scene, scene.start_pose, 1.0)
    )  # nothing drawn in either
    water = mask == 0
    water[:horizon] = False
    assert np.abs(a.astype(int) - b.astype(int))[water].mean() > 1.0
    sky = mask[: horizon - 1] == 0
    assert np.array_equal(a[: horizon - 1][sky], b[: horizon - 1][sky])
    static = [o.id for o in scene.objects if not o.moving]
    assert all(truth_a.get(i).box == truth_b.get(i).box for i in static)


@pytest.mark.parametrize(
    ("task", "layout", "distractors"),
    [(1, "A", "all"), (2, "B", "colour"), (3, "C", "all"), (3, "D", "semantic")],
)
def test_truth_boxes_are_the_bounds_of_each_objects_drawn_pixels(
    task: int, layout: str, distractors: str
) -> None:
    scene = build_scene(task, layout, distractors, seed=2)
    renderer = Renderer(SMALL)
    for pose in (scene.start_pose, (scene.start_pose[0], scene.start_pose[1], scene.start_pose[2] + 0.6)):
        _, truth = renderer.render(scene, pose, 2.0)
        mask = renderer.id_mask(scene, pose, 2.0)
        assert truth == renderer.truth_only(scene, pose, 2.0)
        seen = 0
        for i, obj in enumerate(scene.objects):
            ys, xs = np.nonzero(mask == i + 1)
            entry = truth.get(obj.id)
            if entry.box is None:
                assert len(xs) == 0 and entry.visible_fraction == 0.0
                continue
            seen += 1
            assert entry.box == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
            assert 0.0 < entry.visible_fraction <= 1.0
        assert seen >= 5


def test_visible_fraction_counts_occlusion_against_the_object_rendered_alone() -> None:
    scene = build_scene(3, "A", "all", seed=1)
    renderer = Renderer(SMALL)
    _, truth = renderer.render(scene, scene.start_pose, 0.0)
    full = renderer.id_mask(scene, scene.start_pose, 0.0)
    checked = 0
    for i, obj in enumerate(scene.objects):
        entry = truth.get(obj.id)
        if entry.box is None:
            continue
        x1, y1, x2, y2 = entry.box
        if x1 == 0 or y1 == 0 or x2 == SMALL.width or y2 == SMALL.height:
            continue  # edge-cropped: its alone-render is cropped too
        alone = Renderer(SMALL).id_mask(_scene([obj], seed=1), scene.start_pose, 0.0) == 1
        visible = full == i + 1
        assert not (visible & ~alone).any()  # drawn pixels are the object's own
        assert entry.visible_fraction == pytest.approx(visible.sum() / alone.sum(), abs=1e-6)
        checked += 1
    assert checked >= 5


def test_a_nearer_vessel_hides_a_buoy_and_not_the_other_way_round() -> None:
    buoy = _obj("buoy", "buoy", "green", 0.0, 40.0)
    tug = _obj("tug", "tugboat", "red", 0.0, 25.0)
    renderer = Renderer(SMALL)
    assert renderer.truth_only(_scene([buoy]), NORTH).get("buoy").visible_fraction == 1.0
    hidden = renderer.truth_only(_scene([buoy, tug]), NORTH)
    assert hidden.get("buoy").visible_fraction == 0.0 and hidden.get("buoy").box is None
    in_front = _obj("buoy", "buoy", "green", 0.0, 15.0)
    truth = renderer.truth_only(_scene([in_front, tug]), NORTH)
    assert truth.get("buoy").visible_fraction == 1.0
    assert 0.0 < truth.get("tug").visible_fraction < 1.0


def test_structures_occlude_what_is_behind_them() -> None:
    block = Structure(
        id="shed",
        kind="land",
        polygon=[(-15, 30), (15, 30), (15, 36), (-15, 36)],
        height_m=6.0,
        colour="grey",
    )
    renderer = Renderer(SMALL)
    behind = _scene([_obj("boat", "patrol_boat", "yellow", 0.0, 50.0)], [block])
    assert renderer.truth_only(behind, NORTH).get("boat").box is None
    mask = renderer.id_mask(behind, NORTH)
    assert (mask == STRUCTURE_ID).sum() > 1000
    in_front = _scene([_obj("boat", "patrol_boat", "yellow", 0.0, 20.0)], [block])
    assert renderer.truth_only(in_front, NORTH).get("boat").visible_fraction == 1.0


def test_the_image_edge_crops_the_visible_fraction() -> None:
    renderer = Renderer(SMALL)
    boat = _obj("boat", "patrol_boat", "yellow", 0.0, 20.0)
    # turn until the boat's centre sits on the right image edge
    edge_heading = math.pi / 2 + math.radians(40.0)
    truth = renderer.truth_only(_scene([boat]), (0.0, 0.0, edge_heading)).get("boat")
    assert truth.box is not None and truth.box[2] == SMALL.width
    assert 0.3 < truth.visible_fraction < 0.7


def _alone(obj: SceneObject, width: int = 640) -> tuple[np.ndarray, np.ndarray]:
    renderer = Renderer(CameraConfig(width=width, height=width * 3 // 4))
    scene = _scene([obj])
    frame, _ = renderer.render(scene, NORTH, 0.0)
    return frame, renderer.id_mask(scene, NORTH, 0.0) == 1


def _aspect(obj: SceneObject) -> float:
    _, mask = _alone(obj)
    ys, xs = np.nonzero(mask)
    return (ys.max() - ys.min() + 1) / (xs.max() - xs.min() + 1)


def _upper_fill(category: str) -> float:
    """Filled share of the upper half of the object's box."""
    _, mask = _alone(_obj("a", category, "yellow", 0.0, 30.0))
    ys, xs = np.nonzero(mask)
    top = mask[ys.min() : (ys.min() + ys.max()) // 2 + 1, xs.min() : xs.max() + 1]
    return float(top.mean())


def test_object_kinds_differ_in_shape_not_only_colour() -> None:
    buoy = _aspect(_obj("a", "buoy", "magenta", 0.0, 15.0))
    ball = _aspect(_obj("a", "floating_marker", "magenta", 0.0, 15.0))
    cylinder = _aspect(_obj("a", "cylinder_marker", "magenta", 0.0, 15.0))
    assert buoy > 1.6 and 0.6 < ball < 1.05 and cylinder > 1.3
    # the ball is round: it fills about pi/4 of its box; the upright cylinder nearly all of it
    _, ball_mask = _alone(_obj("a", "floating_marker", "magenta", 0.0, 15.0))
    ys, xs = np.nonzero(ball_mask)
    fill = ball_mask.sum() / ((np.ptp(ys) + 1) * (np.ptp(xs) + 1))
    assert 0.65 < fill < 0.9
    # a tug's tall wheelhouse and funnel fill its box; a patrol boat is long, low, with a thin mast
    tug = _aspect(_obj("a", "tugboat", "yellow", 0.0, 30.0))
    patrol = _aspect(_obj("a", "patrol_boat", "yellow", 0.0, 30.0))
    assert tug > 1.3 * patrol
    assert _upper_fill("tugboat") > 2 * _upper_fill("patrol_boat")


def test_container_ship_carries_coloured_containers() -> None:
    frame, mask = _alone(_obj("ship", "container_ship", "blue", 0.0, 90.0))
    pixels = frame[mask].astype(int)
    reds = ((pixels[:, 0] > 140) & (pixels[:, 1] < 110) & (pixels[:, 2] < 110)).sum()
    oranges = ((pixels[:, 0] > 170) & (pixels[:, 1] > 90) & (pixels[:, 1] < 150) & (pixels[:, 2] < 90)).sum()
    greens = ((pixels[:, 1] > pixels[:, 0] + 30) & (pixels[:, 1] > pixels[:, 2] + 20)).sum()
    assert min(reds, oranges, greens) > 20


def test_magenta_and_red_stay_apart_under_light_and_haze() -> None:
    renderer = Renderer()
    scene = build_scene(1, "A", "colour", seed=5)
    frame, truth = renderer.render(scene, scene.start_pose, 0.0)
    mask = renderer.id_mask(scene, scene.start_pose, 0.0)

    def mean_rgb(object_id: str) -> np.ndarray:
        index = next(i for i, o in enumerate(scene.objects) if o.id == object_id)
        return frame[mask == index + 1].astype(float).mean(axis=0)

    magenta = mean_rgb("magenta_floating_marker")
    red = mean_rgb("distractor_colour_red_floating_marker")
    assert magenta[2] > 0.6 * magenta[0] and magenta[1] < 0.7 * magenta[2]
    assert red[2] < 0.75 * red[0]
    assert truth.get("distractor_colour_red_floating_marker").box is not None


def test_camera_projection_and_config_validation() -> None:
    camera = PinholeCamera(CameraConfig(pitch_deg=0.0))
    ahead = camera.to_camera(np.array([[0.0, 50.0, 1.5]]), NORTH)
    assert np.allclose(camera.project(ahead), [[320.0, 240.0]])
    right = camera.to_camera(np.array([[50.0 * math.tan(math.radians(40)), 50.0, 1.5]]), NORTH)
    assert camera.project(right)[0, 0] == pytest.approx(640.0)
    assert PinholeCamera(CameraConfig(pitch_deg=-3.0)).horizon_v < 240.0
    with pytest.raises(ValidationError, match="width"):
        CameraConfig(width=4)
    with pytest.raises(ValidationError, match="hfov_deg"):
        CameraConfig(hfov_deg=200)


@pytest.mark.parametrize("layout", ("A", "B", "C", "D"))
def test_truth_holds_from_any_pose_in_the_water(layout: str) -> None:
    """Near hulls, inside the near plane, facing quays: boxes stay the drawn pixels' bounds."""
    scene = build_scene(3, layout, "all", seed=1)
    renderer = Renderer(CameraConfig(width=160, height=120))
    rng = np.random.default_rng(7)
    east = [p[0] for p in scene.water_bounds]
    north = [p[1] for p in scene.water_bounds]
    for k in range(12):
        pose = (
            rng.uniform(min(east), max(east)),
            rng.uniform(min(north), max(north)),
            rng.uniform(-math.pi, math.pi),
        )
        _, truth = renderer.render(scene, pose, 0.7 * k)
        mask = renderer.id_mask(scene, pose, 0.7 * k)
        assert truth == renderer.truth_only(scene, pose, 0.7 * k)
        # one object's truth alone is that object's entry of the full truth, for every object
        for obj in scene.objects[:: max(1, len(scene.objects) // 4)]:
            single = renderer.truth_only(scene, pose, 0.7 * k, only=obj.id)
            assert single.objects == [truth.get(obj.id)] and single.target_id == truth.target_id
        for i, entry in enumerate(truth.objects):
            ys, xs = np.nonzero(mask == i + 1)
            if entry.box is None:
                assert len(xs) == 0
            else:
                assert entry.box == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
                assert 0.0 < entry.visible_fraction <= 1.0
            assert entry.distance_m == pytest.approx(
                scene.objects[i].footprint(0.7 * k).distance(Point(pose[:2])), abs=1e-6
            )
