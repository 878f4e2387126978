"""HarbourEnv: gymnasium contract, determinism, episode outcomes, refresh cadence, bad input."""

from __future__ import annotations

import dataclasses
import math
import warnings

import gymnasium
import numpy as np
import pytest

import sim_service
from services.contract import NULL_TARGET_STATE, Z_DIM
from services.errors import ConfigError, InputError
from services.target_state import TargetState
from sim_service.env import EnvConfig, HarbourEnv
from sim_service.governor import GovernorConfig, bow_beams, speed_cap_mps
from sim_service.paths import direct_route_blockers
from sim_service.sensors import O_ENV_DIM, O_ENV_MOTION_FIELDS, beam_angles
from sim_service.world import build_scene


class RecordingSource:
    """A target-state source that records how the environment calls it."""

    def __init__(self, privileged: bool = False, frame_size: tuple[int, int] | None = None) -> None:
        self.privileged = privileged
        self.frame_size = frame_size
        self.calls: list[tuple[str, object]] = []
        self.state = TargetState(chi=1.0, x=0.5, y=0.5, w=0.1, h=0.1, rho=0.01, q=0.9, eta=0.0)

    def reset(self, description: str, seed: int) -> None:
        self.calls.append(("reset", (description, seed)))

    def refresh(self, frame, truth):  # noqa: ANN001 - protocol signature
        self.calls.append(("refresh", (None if frame is None else frame.shape, truth)))
        self.state = dataclasses.replace(self.state, eta=0.0)
        return self.state.to_vector()

    def tick(self):  # noqa: ANN201
        self.calls.append(("tick", None))
        self.state = dataclasses.replace(self.state, eta=min(1.0, self.state.eta + 0.1))
        return self.state.to_vector()


def steer_to(env: HarbourEnv, object_id: str, max_steps: int = 600, infos: list | None = None) -> dict:
    """Pure pursuit toward an object, from ground truth; returns the last info (every step's is
    appended to ``infos`` if given)."""
    target = env.scene.get(object_id)
    info: dict = {}
    for _ in range(max_steps):
        e, n, psi = env.dynamics.state.pose
        te, tn = target.position(env.dynamics.state.time_s)
        err = math.remainder(math.atan2(tn - n, te - e) - psi, 2 * math.pi)
        distance = math.hypot(te - e, tn - n)
        action = np.array([np.clip(3.0 * err, -1, 1), np.clip(0.25 + distance / 15, 0, 1)], np.float32)
        _, _, terminated, truncated, info = env.step(action)
        if infos is not None:
            infos.append(info)
        if terminated or truncated:
            break
    return info


def drive(env: HarbourEnv, action: tuple[float, float], max_steps: int = 600) -> tuple[dict, bool, bool]:
    info: dict = {}
    terminated = truncated = False
    for _ in range(max_steps):
        _, _, terminated, truncated, info = env.step(np.array(action, np.float32))
        if terminated or truncated:
            break
    return info, terminated, truncated


# ----------------------------------------------------------------------------- gymnasium contract
@pytest.mark.parametrize("observation", ["vector", "image"])
def test_check_env_gymnasium_and_sb3(observation: str) -> None:
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    config = EnvConfig(observation=observation, max_episode_steps=60, compute_shortest_path=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # the checkers warn with UserWarning
        gym_check_env(HarbourEnv(config), skip_render_check=True)
        sb3_check_env(HarbourEnv(config), warn=True)


def test_registered_id_and_spaces() -> None:
    env = gymnasium.make(sim_service.ENV_ID)
    assert env.spec is not None and env.spec.max_episode_steps == 600
    obs, info = env.reset(seed=3)
    assert env.observation_space.shape == (O_ENV_DIM + Z_DIM,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert list(obs[O_ENV_DIM:]) == list(NULL_TARGET_STATE)  # no source: null z_t
    for key in ("task", "description", "target_id", "step", "sim_time_s", "pose", "z_t", "refreshed"):
        assert key in info
    assert info["description"] == env.unwrapped.scene.descriptions["seen"]
    env.close()


def test_importing_sim_service_is_light_and_registers_once_gymnasium_loads() -> None:
    import subprocess
    import sys

    code = (
        "import sys, sim_service\n"
        "assert 'gymnasium' not in sys.modules and 'numpy' not in sys.modules, 'heavy import'\n"
        "import gymnasium\n"
        "assert gymnasium.spec(sim_service.ENV_ID).entry_point == 'sim_service.env:HarbourEnv'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_gym_make_step_limit_becomes_a_timeout_outcome() -> None:
    env = gymnasium.make(sim_service.ENV_ID, config=EnvConfig(max_episode_steps=15))
    env.reset(seed=0)
    for step in range(1, 16):
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert not terminated and truncated == (step == 15)
    assert info["outcome"] == "timeout" and info["steps"] == 15
    env.close()


# ----------------------------------------------------------------------------- determinism
def rollout(env: HarbourEnv, seed: int, steps: int = 120) -> tuple[list[np.ndarray], list[float]]:
    rng = np.random.default_rng(123)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-0.4, 1.0, 2).astype(np.float32))
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return observations, rewards


def test_same_seed_same_trajectory_and_observations() -> None:
    env_a, env_b = HarbourEnv(), HarbourEnv()
    obs_a, rew_a = rollout(env_a, 11)
    obs_b, rew_b = rollout(env_b, 11)
    assert len(obs_a) == len(obs_b) and all(np.array_equal(a, b) for a, b in zip(obs_a, obs_b, strict=True))
    assert rew_a == rew_b and env_a.trajectory == env_b.trajectory
    obs_c, _ = rollout(HarbourEnv(), 12)
    assert not all(np.array_equal(a, c) for a, c in zip(obs_a, obs_c, strict=False))


def test_o_env_does_not_depend_on_which_target_is_instructed() -> None:
    """Same seed, same actions: the three tasks differ only in the instruction, so o_env is equal."""
    traces = []
    for task in (1, 2, 3):
        env = HarbourEnv()
        obs, _ = env.reset(seed=5, options={"task": task})
        trace = [obs[:O_ENV_DIM]]
        for k in range(80):
            obs, *_ = env.step(np.array([0.3 * math.sin(k / 10), 0.6], np.float32))
            trace.append(obs[:O_ENV_DIM])
        traces.append(np.stack(trace))
    assert np.array_equal(traces[0], traces[1]) and np.array_equal(traces[0], traces[2])


# ----------------------------------------------------------------------------- outcomes
def test_success_reaches_the_stand_off_region_with_positive_return() -> None:
    env = HarbourEnv()
    for task in (1, 2, 3):
        env.reset(seed=2, options={"task": task})
        info = steer_to(env, env.scene.target_id)
        assert info["outcome"] == "success", (task, info.get("outcome"), info.get("collision_id"))
        assert 120 <= info["steps"] <= 400
        assert info["shortest_path_m"] <= info["path_length_m"] + 1e-6
        assert info["path_length_m"] < 1.2 * info["shortest_path_m"]
        assert info["completion_time_s"] == pytest.approx(0.1 * info["steps"])
        assert info["reward_terms"]["terminal"] == env.config.reward.success_bonus


def test_wrong_target_names_the_object() -> None:
    env = HarbourEnv()
    env.reset(seed=2, options={"task": 1})
    wrong = next(c for c in env.scene.candidate_ids if env.scene.get(c).category == "buoy")
    info = steer_to(env, wrong)
    assert info["outcome"] == "wrong_target" and info["wrong_target_id"] == wrong


def test_proximity_to_standoff_warns_before_a_wrong_target_ending() -> None:
    """The patrol boat's 4 m stand-off region lies beyond the 3 m margin: measured to its outline, the
    penalty never warns before the wrong-target ending; measured to the region's edge, it does."""
    proximity: dict[bool, list[float]] = {}
    for to_standoff in (False, True):
        reward = {"proximity_to_standoff": to_standoff}
        env = HarbourEnv(EnvConfig.model_validate({"reward": reward}))
        env.reset(seed=2, options={"task": 1})
        boat = next(c for c in env.scene.candidate_ids if env.scene.get(c).category == "patrol_boat")
        infos: list[dict] = []
        info = steer_to(env, boat, infos=infos)
        assert info["outcome"] == "wrong_target" and info["wrong_target_id"] == boat
        proximity[to_standoff] = [i["reward_terms"]["proximity"] for i in infos]
    assert proximity[False][-5:] == [0.0] * 5
    assert all(p < -0.05 for p in proximity[True][-3:])
    assert len(proximity[True]) == len(proximity[False])  # the reward never changes the motion


def test_driving_into_the_quay_is_a_collision() -> None:
    env = HarbourEnv()
    env.reset(seed=0, options={"start": (-22.0, 10.0, math.pi)})  # facing the west quay, 8 m off
    info, terminated, truncated = drive(env, (0.0, 1.0))
    assert terminated and not truncated
    assert info["outcome"] == "collision" and info["collision_id"] == "quay_west"
    assert info["reward_terms"]["terminal"] == -env.config.reward.collision_penalty
    with pytest.raises(InputError, match="reset"):
        env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("distractors", ["none", "all"])
def test_paper_scenes_leave_the_direct_route_to_every_target_clear(distractors: str) -> None:
    for task in (1, 2, 3):
        assert direct_route_blockers(build_scene(task, "A", distractors, 0, None, "paper")) == []


@pytest.mark.parametrize(("seed", "task"), [(100_000_009, 1), (100_000_013, 2)])  # training-range scenes
def test_a_blocked_direct_route_ends_a_straight_pursuit_at_the_named_blocker(seed: int, task: int) -> None:
    blockers = direct_route_blockers(build_scene(task, "A", "none", seed, None, "randomised"))
    assert len(blockers) == 1
    env = HarbourEnv(EnvConfig(protocol="randomised"))
    env.reset(seed=seed, options={"task": task})
    info = steer_to(env, env.scene.target_id)
    assert info["outcome"] == "wrong_target" and info["wrong_target_id"] == blockers[0]


@pytest.mark.parametrize("enabled", [False, True])
def test_speed_governor_slows_the_bow_onto_an_obstacle_and_leaves_steering(enabled: bool) -> None:
    config = EnvConfig(governor=GovernorConfig(enabled=enabled))
    env = HarbourEnv(config)
    observation, _ = env.reset(seed=0, options={"start": (-22.0, 10.0, math.pi)})  # facing the quay
    governor, max_speed = config.governor, config.dynamics.vessel.max_speed_mps
    bow = bow_beams(beam_angles(config.sensor), governor)
    beams = slice(len(O_ENV_MOTION_FIELDS), O_ENV_DIM)
    applied, caps = [], []
    terminated = False
    while not terminated:
        ranges = observation[beams] * config.sensor.max_range_m
        caps.append(speed_cap_mps(ranges[bow], governor, max_speed) / max_speed)
        observation, _, terminated, truncated, info = env.step(np.array([0.2, 1.0], np.float32))
        assert not truncated
        # o_env's previous v_cmd is the command as applied; steering passes unchanged
        applied.append(float(observation[O_ENV_MOTION_FIELDS.index("prev_v_cmd")]))
        assert observation[O_ENV_MOTION_FIELDS.index("prev_delta")] == pytest.approx(0.2)
    assert info["outcome"] == "collision" and info["collision_id"] == "quay_west"
    if enabled:
        assert applied == pytest.approx(np.minimum(1.0, caps), abs=1e-6)
        assert applied[0] == pytest.approx(1.0) and applied[-1] < 0.25
        assert env.dynamics.state.surge_mps < 0.25 * max_speed  # a creep at contact, not a ram
    else:
        assert applied == [1.0] * len(applied)
        assert env.dynamics.state.surge_mps > 2.0


def test_leaving_the_water_is_out_of_bounds() -> None:
    env = HarbourEnv()
    env.reset(seed=0, options={"start": (10.0, -8.0, -math.pi / 2)})  # open southern edge 7 m ahead
    info, terminated, _ = drive(env, (0.0, 1.0))
    assert terminated and info["outcome"] == "out_of_bounds"


def test_timeout_is_truncation_not_termination() -> None:
    env = HarbourEnv(EnvConfig(max_episode_steps=25))
    env.reset(seed=0)
    info, terminated, truncated = drive(env, (0.0, 0.0))
    assert truncated and not terminated and info["outcome"] == "timeout" and info["steps"] == 25


def test_reward_terms_sum_and_progress_sign() -> None:
    env = HarbourEnv()
    env.reset(seed=4, options={"task": 1})
    target = env.scene.target()
    e, n, _ = env.dynamics.state.pose
    env.reset(seed=4, options={"task": 1, "start": (e, n, math.atan2(target.north_m - n, target.east_m - e))})
    for _ in range(30):
        _, reward, *_, info = env.step(np.array([0.0, 1.0], np.float32))
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
    assert info["reward_terms"]["progress"] > 0.2  # ~2.5 m/s * 0.1 s toward the target
    assert info["reward_terms"]["alignment"] > -1e-3
    env.reset(seed=4, options={"task": 1, "start": (e, n, math.atan2(n - target.north_m, e - target.east_m))})
    for _ in range(30):
        _, _, *_, info = env.step(np.array([0.0, 1.0], np.float32))
    assert info["reward_terms"]["progress"] < -0.2 and info["reward_terms"]["alignment"] < -0.01


# ----------------------------------------------------------------------------- target-state source
@pytest.mark.parametrize("privileged", [False, True])
def test_refresh_cadence_and_truth_only_when_privileged(privileged: bool) -> None:
    from sim_service.truth import FrameTruth

    source = RecordingSource(privileged=privileged)
    env = HarbourEnv(EnvConfig(refresh_interval=5, truth_in_info=False), target_source=source)
    obs, info = env.reset(seed=9, options={"task": 2})
    assert source.calls[0] == ("reset", (env.scene.descriptions["seen"], 9))
    assert info["refreshed"] and TargetState.from_vector(obs[O_ENV_DIM:]).is_fresh
    for _ in range(12):
        obs, _, _, _, info = env.step(np.array([0.0, 0.5], np.float32))
        assert info["z_t"] == pytest.approx(obs[O_ENV_DIM:].tolist())
    kinds = [kind for kind, _ in source.calls[1:]]
    expected = ["refresh"] + (["tick"] * 4 + ["refresh"]) * 2 + ["tick"] * 2
    assert kinds == expected
    for kind, payload in source.calls[1:]:
        if kind == "refresh":
            frame_shape, truth = payload
            assert frame_shape is None  # frame_size None: nothing rendered
            assert (truth is not None) == privileged
            if privileged:
                assert isinstance(truth, FrameTruth) and truth.target_id == env.scene.target_id
                # without the truth in info, the source is handed the target's entry alone
                assert [o.id for o in truth.objects] == [env.scene.target_id]
    assert "refresh_truth" not in info
    if privileged:  # with it, the full truth (evaluation reads every object)
        source = RecordingSource(privileged=True)
        env = HarbourEnv(EnvConfig(refresh_interval=5, truth_in_info=True), target_source=source)
        env.reset(seed=9, options={"task": 2})
        truth = source.calls[1][1][1]
        assert len(truth.objects) == len(env.scene.objects)


def test_source_frame_size_and_refresh_truth_in_info() -> None:
    source = RecordingSource(frame_size=(64, 48))
    env = HarbourEnv(EnvConfig(refresh_interval=3), target_source=source)
    _, info = env.reset(seed=1)
    assert source.calls[1][1][0] == (48, 64, 3) and source.calls[1][1][1] is None
    assert info["refresh_truth"].target_id == env.scene.target_id  # for evaluation, not the source
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert not info["refreshed"] and "refresh_truth" not in info


def test_image_observation_refreshes_only_on_refresh_steps() -> None:
    env = HarbourEnv(EnvConfig(observation="image", image_size=(40, 32), refresh_interval=4))
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (3, 32, 40) and obs["state"].shape == (O_ENV_DIM,)
    images = [obs["image"]]
    for _ in range(4):
        obs, *_ = env.step(np.array([0.5, 1.0], np.float32))
        images.append(obs["image"])
    assert all(np.array_equal(img, images[0]) for img in images[1:4])
    assert not np.array_equal(images[4], images[0])  # re-rendered after the vessel moved and turned


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("action", [[math.nan, 0.0], [0.0, math.inf], [0.0, 1.5]])
def test_bad_action_raises_input_error_and_does_not_step(action: list[float]) -> None:
    env = HarbourEnv()
    env.reset(seed=0)
    with pytest.raises(InputError, match="action"):
        env.step(np.array(action, np.float32))
    assert env.elapsed_steps == 0 and env.dynamics.state.time_s == 0.0


def test_bad_config_and_options_raise_config_error() -> None:
    env = HarbourEnv()
    with pytest.raises(ConfigError, match="colour"):
        env.reset(seed=0, options={"colour": "red"})
    with pytest.raises(ConfigError, match="layout"):
        env.reset(seed=0, options={"layout": "Z"})
    with pytest.raises(ValueError, match="tasks"):
        EnvConfig(tasks=(4,))


def test_start_on_a_structure_or_outside_the_water_is_refused() -> None:
    env = HarbourEnv()
    with pytest.raises(InputError, match="touches quay_west"):
        env.reset(seed=0, options={"start": (-30.2, 10.0, 0.0)})
    with pytest.raises(InputError, match="outside the water"):
        env.reset(seed=0, options={"start": (10.0, -20.0, 0.0)})
