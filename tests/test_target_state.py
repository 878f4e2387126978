"""The target state z_t (``services.target_state``): the type, building (paper layout), ageing, the cache."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services import contract
from services.errors import ContractError, InputError
from services.target_state import (
    CHI_VALID,
    NULL_TARGET_STATE,
    Z_DIM,
    Z_FIELDS,
    TargetState,
    TargetStateCache,
    age_state,
    build_target_state,
    is_valid,
    null_target_state,
    sigmoid,
)


def test_fields_are_the_wire_layout() -> None:
    assert tuple(f.name for f in dataclasses.fields(TargetState)) == Z_FIELDS
    assert Z_FIELDS == ("chi", "x", "y", "w", "h", "rho", "q", "eta") and Z_DIM == 8
    # the wire contract re-exports the one layout
    assert contract.Z_FIELDS is Z_FIELDS and contract.Z_DIM == Z_DIM
    assert contract.NULL_TARGET_STATE is NULL_TARGET_STATE


def test_vector_round_trip_is_float32_exact() -> None:
    vector = np.array([1.0, 0.3, 0.7, 0.1, 0.2, 0.02, 0.9, 0.4], np.float32)
    state = TargetState.from_vector(vector)
    assert state.x == float(vector[1]) and state.q == float(vector[6]) and state.eta == float(vector[7])
    out = state.to_vector()
    assert out.dtype == np.float32 and out.shape == (Z_DIM,)
    assert out.tobytes() == vector.tobytes()
    # Python floats are rounded to float32 on construction, as on the wire
    assert TargetState.from_vector([1.0, 0.3, 0.7, 0.1, 0.2, 0.02, 0.9, 0.4]) == state
    assert TargetState(*vector.tolist()) == state
    assert TargetState.from_vector(state.to_vector().tolist()) == state


def test_from_vector_rejects_wrong_length() -> None:
    with pytest.raises(ContractError, match="8 values"):
        TargetState.from_vector([1.0, 0.5])
    with pytest.raises(ContractError):
        TargetState.from_vector(np.zeros(9, np.float32))


def test_state_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        TargetState.null().chi = 1.0  # type: ignore[misc]


def test_null_state() -> None:
    null = TargetState.null()
    assert null.to_vector().tolist() == list(NULL_TARGET_STATE)
    assert not null.is_valid and not null.is_fresh and null.eta == 1.0
    assert null_target_state().dtype == np.float32 and tuple(null_target_state()) == NULL_TARGET_STATE
    assert TargetState.from_vector(null_target_state()) == null


def test_one_validity_rule() -> None:
    fresh = TargetState(1.0, 0.5, 0.5, 0.1, 0.1, 0.01, 0.9, 0.0)
    cached = dataclasses.replace(fresh, eta=0.5)
    assert fresh.is_valid and fresh.is_fresh
    assert cached.is_valid and not cached.is_fresh  # a cached target is still a target
    assert dataclasses.replace(fresh, chi=CHI_VALID).is_valid  # chi >= 0.5, not > 0.5
    assert not dataclasses.replace(fresh, chi=0.49).is_valid
    # the same rule for states, vectors and lists
    assert is_valid(fresh) and is_valid(fresh.to_vector()) and is_valid(list(fresh.to_vector()))
    assert not is_valid(None) and not is_valid(TargetState.null()) and not is_valid(null_target_state())
    assert not is_valid([1.0, 0.5])  # not a z_t at all


def test_box_decodes_the_encoded_box() -> None:
    state = TargetState.from_vector([1.0, 0.5, 0.5, 0.25, 0.5, 0.125, 0.9, 0.0])
    assert state.box(320, 240) == pytest.approx((120.0, 60.0, 200.0, 180.0))
    built = build_target_state((100, 50, 200, 150), (400, 200), 0.3, 0.5, 4.0, 2.0)
    assert built.box(400, 200) == pytest.approx((100, 50, 200, 150))


def test_build_target_state_paper_layout() -> None:
    state = build_target_state(
        (100, 50, 200, 150), (400, 200), similarity=0.3, det_score=0.5, alpha=4.0, beta=2.0
    )
    assert isinstance(state, TargetState) and state.is_fresh
    q = 1 / (1 + math.exp(-(4.0 * 0.3 + 2.0 * 0.5)))
    np.testing.assert_allclose(
        state.to_vector(),
        [1, 150 / 400, 100 / 200, 100 / 400, 100 / 200, 100 * 100 / (400 * 200), q, 0],
        rtol=1e-6,
    )
    assert state.q == pytest.approx(q) and state.rho == pytest.approx(state.w * state.h, rel=1e-6)


def test_build_target_state_clips_box_to_image() -> None:
    state = build_target_state((-50, -10, 50, 90), (100, 100), 0.0, 0.0, 1.0, 1.0)
    assert state.w == pytest.approx(0.5) and state.h == pytest.approx(0.9) and state.x == pytest.approx(0.25)
    assert state.q == pytest.approx(0.5)


def test_build_target_state_rejects_bad_input() -> None:
    with pytest.raises(InputError):
        build_target_state((0, 0, 1, 1), (0, 10), 0.1, 0.1, 1, 1)
    with pytest.raises(InputError):
        build_target_state((0, 0, float("nan"), 1), (10, 10), 0.1, 0.1, 1, 1)


def test_sigmoid_is_stable_for_large_inputs() -> None:
    assert sigmoid(1000.0) == 1.0 and sigmoid(-1000.0) == 0.0 and sigmoid(0.0) == 0.5


def test_age_state_accumulates_then_expires() -> None:
    state = build_target_state((0, 0, 10, 10), (100, 100), 0.5, 0.5, 1, 1)
    aged = age_state(state, 5, 10)
    assert aged.eta == pytest.approx(0.5) and aged.chi == 1.0 and aged.x == state.x
    assert age_state(aged, 5, 10).eta == pytest.approx(1.0)
    assert age_state(aged, 6, 10) == TargetState.null()
    assert age_state(TargetState.null(), 1, 10) == TargetState.null()
    assert state.eta == 0.0  # input untouched


def _age_vector(z: np.ndarray, steps: int, max_age_steps: int) -> np.ndarray:
    """Ageing as it was written on the float32 vector before the type existed (the reference)."""
    if float(z[0]) < 0.5:
        return null_target_state()
    eta = float(z[7]) + steps / max_age_steps
    if eta > 1.0 + 1e-9:
        return null_target_state()
    aged = np.array(z, dtype=np.float32, copy=True)
    aged[7] = min(eta, 1.0)
    return aged


@pytest.mark.parametrize("max_age_steps", [3, 7, 10, 13])
def test_age_state_matches_float32_vector_ageing(max_age_steps: int) -> None:
    state = build_target_state((0, 0, 10, 10), (100, 100), 0.5, 0.5, 1, 1)
    vector = state.to_vector()
    for _ in range(max_age_steps + 2):
        state = age_state(state, 1, max_age_steps)
        vector = _age_vector(vector, 1, max_age_steps)
        assert state.to_vector().tobytes() == vector.tobytes()
    assert state == TargetState.null()


def test_age_state_rejects_bad_arguments() -> None:
    with pytest.raises(InputError):
        age_state(TargetState.null(), 1, 0)
    with pytest.raises(InputError):
        age_state(TargetState.null(), -1, 10)


def test_cache_refresh_miss_and_expiry() -> None:
    cache = TargetStateCache(max_age_steps=10, steps_per_refresh=5)
    assert cache.observe(None) == TargetState.null()
    state = build_target_state((10, 10, 20, 20), (100, 100), 0.5, 0.5, 1, 1)
    assert cache.observe(state).eta == 0.0
    miss1 = cache.observe(None)
    assert miss1.chi == 1.0 and miss1.eta == pytest.approx(0.5) and miss1.x == state.x
    assert cache.observe(None).eta == pytest.approx(1.0)
    assert cache.observe(None) == TargetState.null()
    cache.observe(state)
    assert cache.tick(3).eta == pytest.approx(0.3)
    assert cache.observe(state).eta == 0.0  # fresh observation resets the age
    assert cache.observe(TargetState.null()).eta == pytest.approx(0.5)  # a null observation is a miss
    cache.reset()
    assert cache.current == TargetState.null()


def test_cache_rejects_bad_settings() -> None:
    with pytest.raises(InputError):
        TargetStateCache(0, 5)
