"""The one-kernel GPU refinement: in Pallas's interpreter it gives what the XLA form
gives, batched; it lowers to a Triton kernel for CUDA (checked here without a GPU)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2g_jax.geometry import RefineParams, refine_skeleton
from s2g_jax.geometry.refine_fused import refine_skeletons_fused
from s2g_jax.geometry.synthetic import refinement_problem
from s2g_jax.skeleton import tshirt_skeleton

SK = tshirt_skeleton("M")


def _problems(n, seed, num_points=128, num_segments=16):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    xr, obs = jax.vmap(
        lambda k: refinement_problem(
            k, SK.template, SK.edges, SK.edge_category, 0.005, 0.002, num_points, num_segments
        )
    )(keys)
    return xr, obs["points"], obs["point_mask"], obs["segments"], obs["segment_mask"]


def _reference(args, params, num_iters, max_omega):
    return jax.vmap(
        lambda x, p, pm, s, sm: refine_skeleton(
            x, SK.edges, p, pm, s, sm, params, num_iters=num_iters, max_omega=max_omega
        )
    )(*args)


# the second case also sums its points 32 at a time (two chunks of its 64 slots); each
# runs with the set-up in the kernel and split off into the pre-pass kernel
@pytest.mark.parametrize("split", [False, True])
@pytest.mark.parametrize("seed,max_omega,chunk", [(0, 512, 128), (1, 48, 32)])
def test_interpreted_kernel_matches_the_xla_refinement(seed, max_omega, chunk, split):
    xr, p, pm, s, sm = _problems(3, seed)
    # masked-out points and segments in one observation, a cut Omega with max_omega 48
    pm = pm.at[1, 90:].set(False)
    sm = sm.at[2, 5:].set(False)
    args = (xr, p, pm, s, sm)
    params = RefineParams(lambda_len=0.3, learning_rate=2e-3)
    ref = _reference(args, params, 8, max_omega)
    out = refine_skeletons_fused(
        xr, SK.edges, p, pm, s, sm, params, num_iters=8, max_omega=max_omega, interpret=True,
        chunk=chunk, split_setup=split,
    )  # fmt: skip
    if max_omega < p.shape[1]:  # the cut case does cut Omega
        assert np.all(np.asarray(ref.num_omega) > max_omega)
    moved = np.median(np.linalg.norm(np.asarray(ref.x - xr), axis=-1))
    assert moved > 5e-4  # the refinement did move the vertices
    # The sums run in another order. Adam's normalised step turns that rounding in a
    # near-zero gradient component into up to a micrometre: 1 of the 414 coordinates of
    # the cut case is 1.6e-6 m off (chunks 32 and 128); the rest stay within 1e-6 m.
    np.testing.assert_allclose(out.x, ref.x, rtol=0, atol=5e-6)
    off = np.abs(np.asarray(out.x - ref.x)) > 1e-6
    assert off.sum() <= 2, f"{off.sum()} coordinates more than 1e-6 m off"
    np.testing.assert_allclose(out.energy_final, ref.energy_final, rtol=1e-4)
    # At X~ each edge's length term |L - rest| is 0 up to rounding: the two lengths are
    # computed at two places, which the compiler may contract differently (an ulp of L
    # per edge, under 6e-8 m for these edges)
    len_rounding = params.lambda_len * 6e-8
    np.testing.assert_allclose(out.energy_initial, ref.energy_initial, rtol=1e-6,
                               atol=len_rounding)  # fmt: skip
    for k in ("refined", "num_endpoints", "num_omega", "num_omega_used"):
        np.testing.assert_array_equal(getattr(out, k), getattr(ref, k), err_msg=k)


@pytest.mark.parametrize("case", ["degree 6", "no segments", "no points"])
def test_high_degree_vertices_and_empty_inputs_match_the_xla_refinement(case):
    # The kernel holds 4 incident edges per vertex in registers and takes the rest
    # from memory: vertex 0 gets 6 here. Empty point or segment sets take a masked
    # stand-in (a kernel cannot take an empty array).
    xr, p, pm, s, sm = _problems(2, 5)
    edges = SK.edges
    if case == "degree 6":
        extra = jnp.array([[0, 10], [0, 20], [0, 30], [5, 40]], jnp.int32)
        edges = jnp.concatenate([SK.edges, extra])
        assert np.bincount(np.asarray(edges).ravel()).max() == 6
    elif case == "no segments":
        s, sm = s[:, :0], sm[:, :0]
    else:
        p, pm = p[:, :0], pm[:, :0]
    ref = jax.vmap(lambda x, p, pm, s, sm: refine_skeleton(x, edges, p, pm, s, sm, num_iters=8))(
        xr, p, pm, s, sm
    )
    out = refine_skeletons_fused(xr, edges, p, pm, s, sm, num_iters=8, interpret=True,
                                 dense_chunk=32)  # fmt: skip
    assert np.median(np.linalg.norm(np.asarray(ref.x - xr), axis=-1)) > 2e-4  # it moved
    np.testing.assert_allclose(out.x, ref.x, rtol=0, atol=2e-6)
    for k in ("refined", "num_endpoints", "num_omega", "num_omega_used"):
        np.testing.assert_array_equal(getattr(out, k), getattr(ref, k), err_msg=k)


@settings(max_examples=3)
@given(st.data())
def test_random_sizes_masks_and_settings_match_the_xla_refinement(data):
    # sizes that are not powers of 2, fewer points than a dense chunk, cut or uncut
    # Omega, few candidates, random masks and a non-finite point and endpoint, over 8
    # iterations. With as few as two endpoints most vertices feel only the edge-length
    # term, which starts at its kink; before its slope there was 0
    # (`refine.LENGTH_DEADBAND`) rounding chose its sign, and the two forms were 0.8 mm
    # apart after 4 iterations, so this test could only compare one.
    n_p, n_s = data.draw(st.integers(1, 150)), data.draw(st.integers(1, 24))
    max_omega = data.draw(st.one_of(st.none(), st.integers(1, 160)))
    k = data.draw(st.integers(1, 8))
    chunk, dense = data.draw(st.sampled_from([16, 128])), data.draw(st.sampled_from([16, 64]))
    seed, split = data.draw(st.integers(0, 2**16)), data.draw(st.booleans())
    held = data.draw(st.sampled_from([0, 1, 3, 4]))  # chunks of slot data kept in registers
    xr, p, pm, s, sm = _problems(2, seed, num_points=n_p, num_segments=n_s)
    rng = np.random.default_rng(seed)
    pm = pm & jnp.asarray(rng.random(pm.shape) < 0.8)
    sm = sm & jnp.asarray(rng.random(sm.shape) < 0.8)
    p, s = p.at[0, 0, 1].set(jnp.nan), s.at[1, 0, 1, 2].set(jnp.inf)
    ref = jax.vmap(
        lambda x, p, pm, s, sm: refine_skeleton(
            x, SK.edges, p, pm, s, sm, num_iters=8, num_candidates=k, max_omega=max_omega
        )
    )(xr, p, pm, s, sm)
    out = refine_skeletons_fused(
        xr, SK.edges, p, pm, s, sm, num_iters=8, num_candidates=k, max_omega=max_omega,
        interpret=True, chunk=chunk, dense_chunk=dense, split_setup=split, held_chunks=held,
    )  # fmt: skip
    for name in ("refined", "num_endpoints", "num_omega", "num_omega_used"):
        np.testing.assert_array_equal(getattr(out, name), getattr(ref, name), err_msg=name)
    np.testing.assert_allclose(out.x, ref.x, rtol=0, atol=1e-6)
    for name in ("energy_initial", "energy_final"):
        np.testing.assert_allclose(getattr(out, name), getattr(ref, name), rtol=1e-5, atol=1e-12)


@pytest.mark.parametrize("split", [False, True])
def test_the_kernel_takes_no_length_slope_at_the_rest_lengths(split):
    # as `refine.length_slope`: with the point terms off, X~ (every edge at its rest
    # length) must not move, whatever the rounding of the two lengths
    xr, p, pm, s, sm = _problems(2, 7)
    only_len = RefineParams(lambda_seg=0.0, lambda_pcd=0.0, lambda_len=1.0)
    out = refine_skeletons_fused(xr, SK.edges, p, pm, s, sm, only_len, num_iters=3,
                                 interpret=True, split_setup=split)  # fmt: skip
    assert bool(np.all(out.refined))
    np.testing.assert_array_equal(np.asarray(out.x), np.asarray(xr))


def test_bad_rows_are_flagged_and_shapes_checked():
    xr, p, pm, s, sm = _problems(3, 2)
    xr = xr.at[0, 3, 1].set(jnp.nan)  # a non-finite raw skeleton
    pm, sm = pm.at[1].set(False), sm.at[1].set(False)  # nothing observed
    out = refine_skeletons_fused(xr, SK.edges, p, pm, s, sm, num_iters=3, interpret=True)
    assert list(np.asarray(out.refined)) == [False, False, True]
    np.testing.assert_array_equal(out.x[:2], xr[:2])  # given back unchanged
    assert np.all(np.isfinite(np.asarray(out.x[1:]))) and np.all(np.isfinite(out.energy_final))
    empty = refine_skeletons_fused(xr[:0], SK.edges, p[:0], pm[:0], s[:0], sm[:0],
                                   interpret=True)  # fmt: skip
    assert empty.x.shape == (0, *xr.shape[1:]) and empty.refined.shape == (0,)
    with pytest.raises(ValueError, match="point_mask"):
        refine_skeletons_fused(xr, SK.edges, p, pm[:, :10], s, sm, interpret=True)
    with pytest.raises(ValueError, match="x_raw"):
        refine_skeletons_fused(xr[0], SK.edges, p, pm, s, sm, interpret=True)
    # Triton blocks are powers of 2; a chunk that did not divide the padded points
    # would run past them
    with pytest.raises(ValueError, match="chunk must be a power of 2"):
        refine_skeletons_fused(xr, SK.edges, p, pm, s, sm, interpret=True, chunk=48)
    with pytest.raises(ValueError, match="dense_chunk must be a power of 2"):
        refine_skeletons_fused(xr, SK.edges, p, pm, s, sm, interpret=True, dense_chunk=0)
    with pytest.raises(ValueError, match="held_chunks must be an int >= 0"):
        refine_skeletons_fused(xr, SK.edges, p, pm, s, sm, interpret=True, held_chunks=-1)


@pytest.mark.parametrize("split", [False, True])
def test_the_kernel_lowers_to_triton_for_cuda(split):
    # Without a GPU this still runs Pallas's Triton lowering: every op in the kernel
    # must have a Triton form (gathers from refs, one-hot sums, barriers, loops).
    args = _problems(2, 3, num_points=2048, num_segments=128)
    lowered = (
        jax.jit(lambda x, *a: refine_skeletons_fused(x, SK.edges, *a, split_setup=split))
        .trace(*args)
        .lower(lowering_platforms=("cuda",))
    )
    calls = re.findall(r"custom_call @([^(\s]+)", lowered.as_text())
    # the kernel, and with the split set-up the pre-pass before it, as Triton calls
    assert sum("triton" in c for c in calls) == 1 + split, calls
