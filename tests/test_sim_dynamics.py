"""ASV dynamics, range sensor and shortest-path planner on hand-made geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon, box

from services.errors import InputError
from sim_service.dynamics import (
    ASVDynamics,
    DisturbanceConfig,
    DynamicsConfig,
    VesselParams,
    validate_action,
)
from sim_service.paths import free_space, shortest_path_length
from sim_service.sensors import (
    N_BEAMS,
    O_ENV_DIM,
    ObstacleField,
    Owner,
    SensorConfig,
    beam_angles,
    build_o_env,
    o_env_bounds,
    ray_angles,
)

DT = 0.1


def run(dyn: ASVDynamics, action: tuple[float, float], seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        dyn.step(action)


# ----------------------------------------------------------------------------- dynamics
def test_surge_is_a_first_order_lag_to_the_speed_command() -> None:
    dyn = ASVDynamics()
    dyn.reset((0.0, 0.0, 0.0))
    run(dyn, (0.0, 1.0), 1.2)  # one time constant
    assert dyn.state.surge_mps == pytest.approx(2.5 * (1 - math.exp(-1)), rel=0.02)
    run(dyn, (0.0, 1.0), 10.0)
    assert dyn.state.surge_mps == pytest.approx(2.5, rel=1e-3)
    assert dyn.state.east_m > 20.0 and abs(dyn.state.north_m) < 1e-9  # heading 0 = east


def test_heading_is_enu_and_positive_delta_turns_to_port() -> None:
    dyn = ASVDynamics()
    dyn.reset((0.0, 0.0, math.pi / 2))
    run(dyn, (0.0, 1.0), 3.0)
    assert dyn.state.north_m > 3.0 and abs(dyn.state.east_m) < 1e-6
    run(dyn, (1.0, 1.0), 1.0)
    assert dyn.state.heading_rad > math.pi / 2 and dyn.state.yaw_rate_rps > 0
    assert dyn.state.sway_mps < 0  # side-slip outward in a port turn


def test_yaw_rate_limits_and_turn_radius() -> None:
    params = VesselParams()
    dyn = ASVDynamics()
    dyn.reset((0.0, 0.0, 0.0))
    rates, radii = [], []
    for _ in range(300):
        s = dyn.step((1.0, 1.0))
        rates.append(abs(s.yaw_rate_rps))
        if s.yaw_rate_rps > 0.05:
            radii.append(s.surge_mps / s.yaw_rate_rps)
    assert max(rates) <= math.radians(20.0) + 1e-12
    assert max(rates) == pytest.approx(math.radians(20.0), rel=1e-3)
    assert min(radii) >= params.min_turn_radius_m - 1e-9
    # At rest the hull only pivots slowly: |r| <= pivot_speed / R_min.
    dyn.reset((0.0, 0.0, 0.0))
    run(dyn, (1.0, 0.0), 3.0)
    assert abs(dyn.state.yaw_rate_rps) <= params.pivot_speed_mps / params.min_turn_radius_m + 1e-12
    assert dyn.state.yaw_rate_rps > 0


def test_yaw_rate_lag_time_constant() -> None:
    dyn = ASVDynamics()
    dyn.reset((0.0, 0.0, 0.0))
    run(dyn, (0.0, 1.0), 10.0)  # at full speed the cap is 20 deg/s
    run(dyn, (0.5, 1.0), 0.7)
    assert dyn.state.yaw_rate_rps == pytest.approx(math.radians(10.0) * (1 - math.exp(-1)), rel=0.02)


def test_reverse_is_slow_and_zero_command_stops() -> None:
    dyn = ASVDynamics()
    dyn.reset((0.0, 0.0, 0.0))
    run(dyn, (0.0, -1.0), 10.0)
    assert dyn.state.surge_mps == pytest.approx(-0.5, rel=1e-3)
    run(dyn, (0.0, 0.0), 10.0)
    assert abs(dyn.state.surge_mps) < 0.01


@pytest.mark.parametrize(
    ("action", "needle"),
    [
        ((math.nan, 0.0), "delta = nan"),
        ((0.0, math.inf), "v_cmd = inf"),
        ((1.5, 0.0), "delta = 1.5"),
        ((0.0, -2.0), "v_cmd = -2.0"),
        ((0.0,), "1 values"),
        ("fast", "not numeric"),
    ],
)
def test_bad_actions_raise_input_error_naming_the_value(action: object, needle: str) -> None:
    dyn = ASVDynamics()
    dyn.reset((0.0, 0.0, 0.0))
    with pytest.raises(InputError, match=needle.replace("(", r"\(")):
        dyn.step(action)
    assert dyn.state.time_s == 0.0  # nothing advanced


def test_validate_action_accepts_float32_round_off() -> None:
    assert validate_action(np.float32([1.0000001, -1.0])) == (1.0, -1.0)


def test_disturbance_is_seeded_and_drifts_the_hull() -> None:
    config = DynamicsConfig(disturbance=DisturbanceConfig(current_max_mps=0.5, wind_max_mps=10.0))

    def trajectory(seed: int) -> list[tuple[float, float, float]]:
        dyn = ASVDynamics(config)
        dyn.reset((0.0, 0.0, 0.0), seed=seed)
        return [dyn.step((0.0, 0.0)).pose for _ in range(100)]

    a, b, c = trajectory(3), trajectory(3), trajectory(4)
    assert a == b
    assert a != c
    assert math.hypot(a[-1][0], a[-1][1]) > 0.05  # drifted with zero command
    calm = ASVDynamics()
    calm.reset((0.0, 0.0, 0.0), seed=3)
    assert calm.step((0.0, 0.0)).pose == (0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- sensors
@pytest.fixture
def field() -> ObstacleField:
    water = box(-50, -50, 50, 50)
    static = [
        (Owner("wall", "structure"), box(20, -30, 22, 30)),
        (Owner("buoy", "object"), Point(0, 10).buffer(1.0)),
    ]

    def tug(t: float) -> np.ndarray:  # a 2 m x 4 m box sailing west at 1 m/s
        return np.array([[-10 - t, -2], [-8 - t, -2], [-8 - t, 2], [-10 - t, 2]])

    moving = [(Owner("tug", "object"), tug)]
    return ObstacleField(static, water, moving, SensorConfig(sector_deg=180.0, max_range_m=40.0))


def test_beams_measure_distance_to_walls_buoys_and_water(field: ObstacleField) -> None:
    angles = beam_angles(field.config)
    assert len(angles) == N_BEAMS and angles[N_BEAMS // 2] == pytest.approx(0.0)
    assert angles[0] == pytest.approx(-math.pi / 2) and angles[-1] == pytest.approx(math.pi / 2)
    probe = field.probe(0.0, 0.0, 0.0)
    assert probe.ranges_m[N_BEAMS // 2] == pytest.approx(20.0)  # wall face at east 20
    assert probe.ranges_m[-1] == pytest.approx(9.0, abs=0.05)  # port beam meets the buoy (r = 1 at 10 m)
    assert probe.ranges_m[0] == pytest.approx(40.0)  # starboard: water edge at 50 m > max range
    probe = field.probe(0.0, 45.0, math.pi / 2)  # facing north, 5 m from the water edge
    assert probe.ranges_m[N_BEAMS // 2] == pytest.approx(5.0)
    assert probe.in_water
    assert not field.probe(0.0, 60.0, 0.0).in_water


def test_a_buoy_between_two_beams_shows_once_each_beam_casts_several_rays() -> None:
    """A 1.2 m buoy 20 m off, half-way between two beams 12.9 deg apart, slips between single rays;
    with five rays a beam, the beams whose share of the sector it lies in report its range."""
    spacing = math.pi / (N_BEAMS - 1)
    bearing = spacing * 0.5  # half-way between the bow beam and the next one to port
    centre = (20.0 * math.cos(bearing), 20.0 * math.sin(bearing))
    static = [(Owner("buoy", "object"), Point(*centre).buffer(0.6))]
    water = box(-100, -100, 100, 100)
    single = ObstacleField(static, water, config=SensorConfig(max_range_m=40.0, rays_per_beam=1))
    several = ObstacleField(static, water, config=SensorConfig(max_range_m=40.0, rays_per_beam=5))
    assert np.all(single.probe(0.0, 0.0, 0.0).ranges_m == pytest.approx(40.0))
    ranges = several.probe(0.0, 0.0, 0.0).ranges_m
    hit = np.flatnonzero(ranges < 40.0)
    # It straddles the two beams' shares, so the outer rays of both meet its near side.
    assert set(hit) == {N_BEAMS // 2, N_BEAMS // 2 + 1}
    assert np.all((ranges[hit] > 19.3) & (ranges[hit] < 20.0))
    rays = ray_angles(several.config).reshape(N_BEAMS, 5)
    # Each beam's rays sit inside its share of the sector, centred on the beam.
    assert np.allclose(rays.mean(axis=1), beam_angles(several.config))
    assert np.all(np.ptp(rays, axis=1) < spacing)
    assert np.allclose(rays[:, 2], beam_angles(several.config))  # one ray along each beam


def test_clearance_matches_shapely_distance(field: ObstacleField) -> None:
    rng = np.random.default_rng(0)
    geoms = {"wall": box(20, -30, 22, 30), "buoy": Point(0, 10).buffer(1.0)}
    for _ in range(20):
        e, n = rng.uniform(-40, 15, size=2)
        probe = field.probe(e, n, 0.0)
        for name, geom in geoms.items():
            expected = geom.exterior.distance(Point(e, n))
            assert probe.clearance_m[field.index(name)] == pytest.approx(expected, abs=0.03)


def test_moving_traffic_is_resampled(field: ObstacleField) -> None:
    before = field.probe(0.0, 0.0, math.pi).clearance_m[field.index("tug")]
    field.update(5.0)
    after = field.probe(0.0, 0.0, math.pi)
    assert before == pytest.approx(8.0) and after.clearance_m[field.index("tug")] == pytest.approx(13.0)
    assert after.ranges_m[N_BEAMS // 2] == pytest.approx(13.0)


def test_traffic_moved_in_place_probes_as_a_field_built_at_that_time(field: ObstacleField) -> None:
    """Later updates overwrite the traffic segments in place; the probe must equal a fresh field's."""
    field.update(0.0)
    for t in (1.5, 3.25, 7.0):
        field.update(t)
        fresh = ObstacleField(
            [
                (Owner("wall", "structure"), box(20, -30, 22, 30)),
                (Owner("buoy", "object"), Point(0, 10).buffer(1.0)),
            ],
            box(-50, -50, 50, 50),
            [(Owner("tug", "object"), field._moving[0][1])],
            field.config,
        )
        fresh.update(t)
        for pose in ((0.0, 0.0, math.pi), (-12.0, 5.0, -1.0), (5.0, -3.0, 0.3)):
            moved, built = field.probe(*pose), fresh.probe(*pose)
            np.testing.assert_array_equal(moved.ranges_m, built.ranges_m)
            np.testing.assert_array_equal(moved.clearance_m, built.clearance_m)


def test_traffic_whose_outline_changes_shape_is_rebuilt() -> None:
    """A footprint given as a geometry, or with a new vertex count, takes the full rebuild."""

    def growing(t: float) -> Polygon | np.ndarray:
        if t < 1.0:
            return np.array([[-10.0, -2.0], [-8.0, -2.0], [-8.0, 2.0], [-10.0, 2.0]])
        return Point(-9.0 - t, 0.0).buffer(2.0)

    field = ObstacleField([], box(-50, -50, 50, 50), [(Owner("tug", "object"), growing)], SensorConfig())
    assert field.probe(0.0, 0.0, math.pi).clearance_m[field.index("tug")] == pytest.approx(8.0)
    field.update(3.0)
    assert field.probe(0.0, 0.0, math.pi).clearance_m[field.index("tug")] == pytest.approx(10.0, abs=0.05)


def test_o_env_layout_and_bounds() -> None:
    ranges = np.linspace(0.0, 50.0, N_BEAMS)
    o = build_o_env(1.25, -3.0, 0.1, (0.5, -0.25), ranges, 2.5, math.radians(20), 40.0)
    assert o.shape == (O_ENV_DIM,) and o.dtype == np.float32
    assert o[0] == pytest.approx(0.5) and o[1] == -1.0 and o[2] == pytest.approx(0.1 / math.radians(20))
    assert list(o[3:5]) == [0.5, -0.25]
    assert o[5] == 0.0 and o[-1] == 1.0  # clipped to [0, 1]
    low, high = o_env_bounds()
    assert np.all(o >= low) and np.all(o <= high)


# ----------------------------------------------------------------------------- shortest path
def test_shortest_path_direct_and_around_a_wall() -> None:
    water = box(-50, -50, 50, 50)
    target = Point(30, 0).buffer(1.0)
    goal = target.buffer(3.0)
    direct = shortest_path_length(free_space(water, [(target, 0.8)], 0.8), (0.0, 0.0), goal)
    assert direct == pytest.approx(26.0, abs=0.1)
    wall = box(10, -10, 12, 10)
    around = shortest_path_length(free_space(water, [(target, 0.8), (wall, 0.8)], 0.8), (0.0, 0.0), goal)
    # Over the wall's corner (inflated by 0.8 m), then straight to the goal circle (radius 4).
    expected = math.hypot(9.2, 10.8) + 3.6 + math.hypot(30 - 12.8, 10.8) - 4.0
    assert expected - 0.5 < around < expected + 0.1
    assert around > direct + 5


def test_shortest_path_unreachable_and_candidate_regions_block() -> None:
    water = box(-50, -50, 50, 50)
    goal = Point(30, 0).buffer(4.0)
    ring = Point(30, 0).buffer(9.0).difference(Point(30, 0).buffer(7.0))
    assert shortest_path_length(free_space(water, [(ring, 0.8)], 0.8), (0.0, 0.0), goal) == math.inf
    # A candidate's stand-off region (grown by its stand-off, not the hull radius) forces a detour.
    blocker = Point(15, 0).buffer(1.0)
    thin = shortest_path_length(free_space(water, [(blocker, 0.8)], 0.8), (0.0, 0.0), goal)
    wide = shortest_path_length(free_space(water, [(blocker, 6.0)], 0.8), (0.0, 0.0), goal)
    assert wide > thin > 26.0 - 1e-6


def test_start_inside_obstacle_margin_counts_the_lead_in() -> None:
    water = Polygon([(-50, -50), (50, -50), (50, 50), (-50, 50)])
    goal = Point(30, 0).buffer(4.0)
    length = shortest_path_length(free_space(water, [], 0.8), (-49.9, 0.0), goal)
    assert length == pytest.approx(0.7 + (30 - 4 + 49.2), abs=0.05)
