"""The online plant (`servo.plant_update`, `ServoParams.plant_rate`) against float64
NumPy, and a servo that learns a plant the fixed one gets wrong."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2g_jax.geometry.kabsch import rot2
from s2g_jax.servo import (
    MOVING,
    ServoParams,
    adaptive_gain,
    arm_displacements,
    compensate,
    init_servo,
    invert_plant,
    servo_update,
)
from s2g_jax.servo.gains import GainsFileError, servo_params_from_dict
from s2g_jax.servo.plant_update import broyden_update, measured_pair_move, wrap_angle


def rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.05, 0.4), st.floats(-3.1, 3.1),
    st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-1.5, 1.5),
)  # fmt: skip
def test_measured_pair_move_recovers_a_rigid_move(mx, my, half, phi, dx, dy, turn):
    mid = np.array([mx, my])
    d = half * np.array([np.cos(phi), np.sin(phi)])
    before = np.stack([mid + d, mid - d])
    after = (before - mid) @ rot(turn).T + mid + [dx, dy]
    got = np.asarray(
        measured_pair_move(jnp.asarray(before, jnp.float32), jnp.asarray(after, jnp.float32))
    )
    np.testing.assert_allclose(got, [dx, dy, turn], atol=2e-5)


def test_measured_pair_move_undoes_the_cells_pair_move():
    from s2g_jax.sim.response import pair_move

    rng = np.random.default_rng(0)
    for _ in range(5):
        tools = jnp.asarray(rng.normal(size=(2, 3)) * 0.2, jnp.float32)
        move = jnp.asarray(rng.normal(size=3) * [0.01, 0.01, 0.1], jnp.float32)
        after = tools + pair_move(tools, move)
        got = measured_pair_move(tools[:, :2], after[:, :2])
        np.testing.assert_allclose(np.asarray(got), np.asarray(move), atol=2e-6)


def test_measured_pair_move_of_coincident_grasps_has_no_turn():
    p = jnp.zeros((2, 2))
    np.testing.assert_allclose(
        np.asarray(measured_pair_move(p, p + 0.01)), [0.01, 0.01, 0.0], atol=1e-7
    )
    assert np.isclose(float(wrap_angle(jnp.float32(3 * np.pi / 2))), -np.pi / 2, atol=1e-6)


def broyden_reference(b, s, y, rate, radius):
    w2 = np.array([1.0, 1.0, radius**2])
    return b + rate * np.outer(y - b @ s, w2 * s) / np.sum(w2 * s * s)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 1.0), st.floats(0.02, 0.5))
def test_broyden_update_against_float64(seed, rate, radius):
    rng = np.random.default_rng(seed)
    b = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    s = rng.normal(size=3) * [0.01, 0.01, 0.05]
    y = rng.normal(size=3) * [0.01, 0.01, 0.05]
    args = [jnp.asarray(a, jnp.float32) for a in (b, s, y)]
    got, ok = broyden_update(*args, rate, radius)
    assert bool(ok)
    want = broyden_reference(b, s, y, rate, radius)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-4)
    # rate 1 satisfies the secant condition: the new plant predicts the answer
    full, _ = broyden_update(*args, 1.0, radius)
    np.testing.assert_allclose(np.asarray(full) @ s, y, atol=1e-5)
    # jit and vmap agree with the plain call
    jitted = jax.jit(broyden_update)(*args, rate, radius)[0]
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(got), rtol=1e-6, atol=1e-7)
    stacked = jax.vmap(broyden_update, in_axes=(None, 0, 0, None, None))(
        args[0], jnp.stack([args[1], args[1]]), jnp.stack([args[2], args[2]]), rate, radius
    )[0]
    np.testing.assert_allclose(np.asarray(stacked[1]), np.asarray(got), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    "move, answer, min_move",
    [
        ([0.0, 0.0, 0.0], [0.01, 0.0, 0.0], 0.0),  # no move: nothing to learn from
        ([0.001, 0.0, 0.0], [0.01, 0.0, 0.0], 0.002),  # shorter than min_move
        ([0.01, 0.0, 0.0], [np.nan, 0.0, 0.0], 0.0),  # an answer that is not finite
        ([0.01, np.inf, 0.0], [0.01, 0.0, 0.0], 0.0),  # a move that is not finite
    ],
)
def test_broyden_update_learns_nothing_from_bad_moves(move, answer, min_move):
    b = jnp.eye(3) * 0.5
    got, ok = broyden_update(b, jnp.asarray(move), jnp.asarray(answer), 1.0, 0.1, min_move)
    assert not bool(ok)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(b))


def test_broyden_update_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="move"):
        broyden_update(jnp.eye(3), jnp.zeros(2), jnp.zeros(3), 1.0)


def run_linear_world(params, true_plant, start, ticks=40):
    """A single-region 'garment' that answers a pair move m (about the grasps' midpoint)
    with the print motion true_plant @ m (the same coordinates), run by servo_update."""
    arms = jnp.array([[-0.4, 0.2], [-0.4, -0.2]])
    err = jnp.asarray(start, jnp.float32)
    state = init_servo()
    a = jnp.asarray(true_plant, jnp.float32)

    @jax.jit
    def tick(state, err, arms):
        state, disp, info = servo_update(params, state, err[None], jnp.ones(1, bool), True, arms)
        c = jnp.mean(arms, axis=0)
        wanted = compensate(err, c)
        new_arms = arms + disp
        left = wanted - a @ measured_pair_move(arms, new_arms)  # still wanted, about c
        err = jnp.concatenate([left[:2] + (jnp.eye(2) - rot2(left[2])) @ c, left[2:]])  # about 0
        return state, err, new_arms, info.reason

    for _ in range(ticks):
        state, err, arms, reason = tick(state, err, arms)
    return state, np.asarray(err), int(reason)


# The print follows 40 % of a pull, 60 % of a shift and turns against the pair.
TRUE_PLANT = np.array([[0.4, 0.05, 0.0], [0.0, 0.6, 0.02], [0.0, -0.5, -0.3]])
START = [0.01, -0.015, 0.03]


def test_learned_plant_aligns_where_the_fixed_one_cannot():
    base = dict(max_regional_loops=10, max_inner_ticks=40, plant_damping=0.01)
    fixed = ServoParams(**base)
    learning = ServoParams(**base, plant_rate=1.0, plant_min_move=1e-4)
    s_fixed, e_fixed, _ = run_linear_world(fixed, TRUE_PLANT, START)
    s_learn, e_learn, reason = run_linear_world(learning, TRUE_PLANT, START)
    # the identity plant turns the pair the wrong way round: the turn error grows
    assert abs(e_fixed[2]) > abs(START[2])
    np.testing.assert_array_equal(np.asarray(s_fixed.plant_change), np.zeros((3, 3)))
    # learning the plant from its own moves aligns within tolerance
    assert np.all(np.abs(e_learn) <= np.asarray(learning.tolerance)), e_learn
    assert reason != MOVING and bool(s_learn.done)
    learned = np.eye(3) + np.asarray(s_learn.plant_change)
    assert learned[2, 2] < 0  # it found that the print turns against the pair


def test_zero_rate_gives_the_fixed_plants_commands():
    # every command with rate 0 is the fixed plant's, computed by hand from the pieces
    p = ServoParams(plant=jnp.diag(jnp.array([2.0, 0.5, 1.0])), plant_damping=0.01)
    rng = np.random.default_rng(3)
    state, arms = init_servo(), jnp.array([[-0.4, 0.2], [-0.4, -0.2]])
    step = jax.jit(lambda st, e, a: servo_update(p, st, e[None], jnp.ones(1, bool), True, a))
    for _ in range(5):
        err = jnp.asarray(rng.normal(size=3) * [0.01, 0.01, 0.03], jnp.float32)
        state, disp, info = step(state, err, arms)
        c = jnp.mean(arms, axis=0)
        delta = adaptive_gain(compensate(err, c), p.k_min, p.k_max, p.epsilon)
        delta = invert_plant(delta, p.plant, p.plant_damping, p.plant_radius)
        want = jax.jit(arm_displacements)(delta, arms, c)
        assert int(info.reason) == MOVING
        np.testing.assert_allclose(np.asarray(disp), np.asarray(want), rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(np.asarray(state.plant_change), np.zeros((3, 3)))
        arms = arms + disp


def test_gains_file_checks_the_learning_keys():
    p = servo_params_from_dict({"plant_rate": 0.5, "plant_damping": 0.01, "plant_min_move": 0})
    assert float(p.plant_rate) == 0.5 and float(p.plant_min_move) == 0.0
    with pytest.raises(GainsFileError, match="plant_rate"):
        servo_params_from_dict({"plant_rate": 1.5, "plant_damping": 0.01})
    with pytest.raises(GainsFileError, match="plant_damping"):
        servo_params_from_dict({"plant_rate": 0.5})
    with pytest.raises(GainsFileError, match="plant_min_move"):
        servo_params_from_dict({"plant_min_move": -1.0})
