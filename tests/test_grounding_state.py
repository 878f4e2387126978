"""z_t construction (paper layout), ageing and the per-session cache."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grounding_service.state import TargetStateCache, age_state, build_target_state, sigmoid
from services.contract import NULL_TARGET_STATE
from services.errors import InputError


def test_build_target_state_paper_layout() -> None:
    z = build_target_state(
        (100, 50, 200, 150), (400, 200), similarity=0.3, det_score=0.5, alpha=4.0, beta=2.0
    )
    assert z.dtype == np.float32 and z.shape == (8,)
    q = 1 / (1 + math.exp(-(4.0 * 0.3 + 2.0 * 0.5)))
    np.testing.assert_allclose(
        z, [1, 150 / 400, 100 / 200, 100 / 400, 100 / 200, 100 * 100 / (400 * 200), q, 0], rtol=1e-6
    )


def test_build_target_state_clips_box_to_image() -> None:
    z = build_target_state((-50, -10, 50, 90), (100, 100), 0.0, 0.0, 1.0, 1.0)
    assert z[3] == pytest.approx(0.5) and z[4] == pytest.approx(0.9) and z[1] == pytest.approx(0.25)
    assert z[6] == pytest.approx(0.5)


def test_build_target_state_rejects_bad_input() -> None:
    with pytest.raises(InputError):
        build_target_state((0, 0, 1, 1), (0, 10), 0.1, 0.1, 1, 1)
    with pytest.raises(InputError):
        build_target_state((0, 0, float("nan"), 1), (10, 10), 0.1, 0.1, 1, 1)


def test_sigmoid_is_stable_for_large_inputs() -> None:
    assert sigmoid(1000.0) == 1.0 and sigmoid(-1000.0) == 0.0 and sigmoid(0.0) == 0.5


def test_age_state_accumulates_then_expires() -> None:
    z = build_target_state((0, 0, 10, 10), (100, 100), 0.5, 0.5, 1, 1)
    aged = age_state(z, 5, 10)
    assert aged[7] == pytest.approx(0.5) and aged[0] == 1.0
    assert age_state(aged, 5, 10)[7] == pytest.approx(1.0)
    assert tuple(age_state(aged, 6, 10)) == NULL_TARGET_STATE
    assert tuple(age_state(np.asarray(NULL_TARGET_STATE, np.float32), 1, 10)) == NULL_TARGET_STATE
    assert z[7] == 0.0  # input untouched


def test_cache_refresh_miss_and_expiry() -> None:
    cache = TargetStateCache(max_age_steps=10, steps_per_refresh=5)
    assert tuple(cache.observe(None)) == NULL_TARGET_STATE
    z = build_target_state((10, 10, 20, 20), (100, 100), 0.5, 0.5, 1, 1)
    assert cache.observe(z)[7] == 0.0
    miss1 = cache.observe(None)
    assert miss1[0] == 1.0 and miss1[7] == pytest.approx(0.5) and miss1[1] == pytest.approx(z[1])
    assert cache.observe(None)[7] == pytest.approx(1.0)
    assert tuple(cache.observe(None)) == NULL_TARGET_STATE
    cache.observe(z)
    assert cache.tick(3)[7] == pytest.approx(0.3)
    assert cache.observe(z)[7] == 0.0  # fresh observation resets the age
    cache.reset()
    assert tuple(cache.current) == NULL_TARGET_STATE


def test_cache_rejects_bad_settings() -> None:
    with pytest.raises(InputError):
        TargetStateCache(0, 5)
