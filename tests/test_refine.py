import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax import tshirt_skeleton
from s2g_jax.geometry import RefineParams, refine_skeleton, refinement_energy
from s2g_jax.geometry.synthetic import perturb_skeleton, sample_skeleton_observation

SK = tshirt_skeleton("M")
EDGES = np.asarray(SK.edges)


def observation(seed, n_pts=256, n_seg=48, spread=0.005, noise=0.0005):
    return sample_skeleton_observation(
        jax.random.PRNGKey(seed),
        SK.template,
        SK.edges,
        SK.edge_category,
        n_pts,
        n_seg,
        surface_spread=spread,
        noise=noise,
    )


KEYS = ("points", "point_mask", "segments", "segment_mask")


def args_of(obs):
    return SK.edges, obs["points"], obs["point_mask"], obs["segments"], obs["segment_mask"]


def seg_d2_np(p, a, b):
    ab = b - a
    s = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0, 1)
    d = p - a - s[..., None] * ab
    return np.sum(d * d, -1)


def energy_np(x, x_raw, pts, pmask, segs, smask, lam=(0.7, 0.2, 0.1), delta=0.01):
    """Eq. 13 in float64 NumPy, written independently of the library."""
    x, x_raw = np.asarray(x, np.float64), np.asarray(x_raw, np.float64)
    pts, segs = np.asarray(pts, np.float64), np.asarray(segs, np.float64)
    a, b = x[EDGES[:, 0]], x[EDGES[:, 1]]
    ar, br = x_raw[EDGES[:, 0]], x_raw[EDGES[:, 1]]
    ends = segs.reshape(-1, 3)[np.repeat(np.asarray(smask), 2)]
    dx = lambda p, a, b: seg_d2_np(p[:, None], a[None], b[None]).min(1)  # noqa: E731
    pts = pts[np.asarray(pmask)]
    omega = pts[dx(pts, ar, br) < delta**2]
    e_seg = dx(ends, a, b).mean() if len(ends) else 0.0
    e_pcd = dx(omega, a, b).mean() if len(omega) else 0.0
    e_len = np.mean(np.abs(np.linalg.norm(a - b, axis=1) - np.linalg.norm(ar - br, axis=1)))
    return lam[0] * e_seg + lam[1] * e_pcd + lam[2] * e_len


def edge_set_distance(xa, xb, n=20):
    """Symmetric mean distance between the edge polylines of two skeletons (float64)."""
    s = np.linspace(0, 1, n)[:, None, None]
    out = []
    for u, v in ((xa, xb), (xb, xa)):
        u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
        samples = (u[EDGES[:, 0]] + s * (u[EDGES[:, 1]] - u[EDGES[:, 0]])).reshape(-1, 3)
        out.append(
            np.sqrt(
                seg_d2_np(samples[:, None], v[EDGES[:, 0]][None], v[EDGES[:, 1]][None]).min(1)
            ).mean()
        )
    return float(np.mean(out))


@pytest.mark.parametrize("method", ["exact", "candidates"])
def test_energy_matches_float64_reference(method):
    obs = observation(1)
    x_raw = perturb_skeleton(jax.random.PRNGKey(2), SK.template, 0.01, 0.003)
    x = x_raw + 0.002 * jax.random.normal(jax.random.PRNGKey(3), x_raw.shape)
    e = refinement_energy(x, x_raw, *args_of(obs), method=method)
    ref = energy_np(
        x, x_raw, obs["points"], obs["point_mask"], obs["segments"], obs["segment_mask"]
    )
    np.testing.assert_allclose(float(e), ref, rtol=1e-4)


def test_gradient_matches_finite_differences_of_reference():
    obs = observation(4, n_pts=128, n_seg=24)
    x_raw = perturb_skeleton(jax.random.PRNGKey(5), SK.template, 0.01, 0.003)
    x = np.asarray(x_raw, np.float64) + np.random.default_rng(0).normal(0, 0.002, x_raw.shape)
    g = np.asarray(
        jax.grad(refinement_energy)(
            jnp.asarray(x, jnp.float32), x_raw, *args_of(obs), method="exact"
        )
    )
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(12):
        i, j = rng.integers(SK.num_vertices), rng.integers(3)
        xp, xm = x.copy(), x.copy()
        xp[i, j] += h
        xm[i, j] -= h
        fd = (
            energy_np(
                xp, x_raw, *[obs[k] for k in ("points", "point_mask", "segments", "segment_mask")]
            )
            - energy_np(
                xm, x_raw, *[obs[k] for k in ("points", "point_mask", "segments", "segment_mask")]
            )
        ) / (2 * h)
        assert abs(g[i, j] - fd) <= 2e-3 * max(np.abs(g).max(), 1e-9) + 1e-7, (i, j, g[i, j], fd)


@pytest.mark.parametrize("method", ["exact", "candidates"])
def test_the_length_term_has_no_slope_at_the_rest_lengths(method):
    # At X~ every edge is at its rest length, where |L - rest| has its kink; the two
    # lengths differ there by rounding only, which must not pick a direction. With
    # the point terms off, nothing may move, and 1 mm away the slope is back.
    obs = observation(3, n_pts=128, n_seg=24)
    x_raw = perturb_skeleton(jax.random.PRNGKey(4), SK.template, 0.01, 0.003)
    only_len = RefineParams(lambda_seg=0.0, lambda_pcd=0.0, lambda_len=1.0)
    g = jax.grad(refinement_energy)(x_raw, x_raw, *args_of(obs), only_len, method=method)
    np.testing.assert_array_equal(np.asarray(g), 0.0)
    res = refine_skeleton(x_raw, *args_of(obs), only_len, num_iters=3, method=method)
    np.testing.assert_array_equal(np.asarray(res.x), np.asarray(x_raw))
    moved = x_raw.at[0, 0].add(1e-3)
    e = lambda x: energy_np(x, x_raw, *[obs[k] for k in KEYS], lam=(0.0, 0.0, 1.0))  # noqa: E731
    x64, h = np.asarray(moved, np.float64), 1e-6
    step = np.zeros_like(x64)
    step[0, 0] = h
    fd = (e(x64 + step) - e(x64 - step)) / (2 * h)
    g = jax.grad(refinement_energy)(moved, x_raw, *args_of(obs), only_len, method=method)
    assert abs(fd) > 1e-3 and abs(float(g[0, 0]) - fd) < 1e-3 * abs(fd)


def test_refinement_lowers_energy_and_recovers_a_rigidly_moved_skeleton():
    obs = observation(6, n_pts=1024, n_seg=96, spread=0.0, noise=0.0)
    x_raw = perturb_skeleton(jax.random.PRNGKey(7), SK.template, 0.006, 0.0)
    before = edge_set_distance(x_raw, SK.template)
    res = refine_skeleton(x_raw, *args_of(obs))  # the paper's 50 iterations
    assert bool(res.refined)
    assert float(res.energy_final) < 0.7 * float(res.energy_initial)
    assert edge_set_distance(res.x, SK.template) < 0.7 * before
    res = refine_skeleton(x_raw, *args_of(obs), num_iters=200)  # converged further
    assert float(res.energy_final) < 0.2 * float(res.energy_initial)
    assert edge_set_distance(res.x, SK.template) < 0.35 * before


def test_candidates_match_exact_refinement():
    obs = observation(8, n_pts=512, n_seg=64, spread=0.01, noise=0.001)
    x_raw = perturb_skeleton(jax.random.PRNGKey(9), SK.template, 0.005, 0.002)
    a = refine_skeleton(x_raw, *args_of(obs), method="exact")
    # every point is in Omega here; max_omega=None keeps them all (the cut is tested below)
    b = refine_skeleton(x_raw, *args_of(obs), method="candidates", num_candidates=8,
                        max_omega=None)  # fmt: skip
    # The refinement itself moves single vertices by up to ~0.5 mm when its input
    # moves by 0.1 um (Adam on directions the energy barely constrains), so the two
    # methods are compared against that floor: the exact method's own answer to a
    # nudged input. Most vertices must agree to 1 um, and the energies to 1e-3.
    nudged = x_raw + 1e-7 * jax.random.normal(jax.random.PRNGKey(10), x_raw.shape)
    a2 = refine_skeleton(nudged, *args_of(obs), method="exact").x
    dev = np.linalg.norm(np.asarray(a.x - b.x), axis=-1)
    floor = np.linalg.norm(np.asarray(a.x - a2), axis=-1)
    assert np.median(dev) < 1e-6
    assert dev.max() < max(2 * floor.max(), 1e-4)
    assert abs(float(a.energy_final - b.energy_final)) <= 1e-3 * float(a.energy_final)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hand_written_candidate_gradient_matches_autodiff(seed):
    from s2g_jax.geometry.refine import _candidate_problem

    obs = observation(20 + seed, n_pts=300, n_seg=40, spread=0.01, noise=0.001)
    obs["point_mask"] = obs["point_mask"].at[:30].set(False)
    obs["segment_mask"] = obs["segment_mask"].at[:5].set(False)
    x_raw = perturb_skeleton(jax.random.PRNGKey(30 + seed), SK.template, 0.005, 0.002)
    params = RefineParams(lambda_seg=0.5 + 0.1 * seed, lambda_len=0.3)
    energy, grad, *_ = _candidate_problem(
        x_raw, SK.edges, obs["points"], obs["point_mask"], obs["segments"],
        obs["segment_mask"], params, 8,
    )  # fmt: skip
    x = x_raw + 0.004 * jax.random.normal(jax.random.PRNGKey(40 + seed), x_raw.shape)
    xs = [x[:, i] for i in range(3)]
    # jitted (op-by-op dispatch of these graphs took ~30 s); same values as eager
    ref = jax.jit(
        jax.value_and_grad(
            lambda x: refinement_energy(x, x_raw, *args_of(obs), params, method="candidates")
        )
    )
    e_ref, auto = ref(x)
    hand = jax.jit(lambda xs: jnp.stack(grad(xs), -1))(xs)
    np.testing.assert_allclose(hand, auto, atol=1e-6 * float(jnp.abs(auto).max()) + 1e-9)
    np.testing.assert_allclose(float(jax.jit(energy)(xs)), float(e_ref), rtol=1e-5)


def test_omega_cap_keeps_all_of_a_thin_band_and_reports_a_cut():
    obs = observation(13, n_pts=400, n_seg=32, spread=0.05, noise=0.001)
    x_raw = perturb_skeleton(jax.random.PRNGKey(14), SK.template, 0.005, 0.002)
    full = refine_skeleton(x_raw, *args_of(obs), max_omega=None)
    n = int(full.num_omega)
    assert 0 < n < 400 and int(full.num_omega_used) == n
    fits = refine_skeleton(x_raw, *args_of(obs), max_omega=n)  # exactly room for Omega
    np.testing.assert_array_equal(np.asarray(fits.x), np.asarray(full.x))
    assert int(fits.num_omega_used) == n
    cut = refine_skeleton(x_raw, *args_of(obs), max_omega=n // 2)
    assert int(cut.num_omega) == n and int(cut.num_omega_used) == n // 2
    assert bool(cut.refined) and bool(jnp.all(jnp.isfinite(cut.x)))
    with pytest.raises(ValueError, match="max_omega"):
        refine_skeleton(x_raw, *args_of(obs), max_omega=0)


def test_empty_and_bad_inputs_return_input_with_flag():
    obs = observation(10)
    x_raw = perturb_skeleton(jax.random.PRNGKey(11), SK.template)
    none_p = jnp.zeros_like(obs["point_mask"])
    none_s = jnp.zeros_like(obs["segment_mask"])
    res = refine_skeleton(x_raw, SK.edges, obs["points"], none_p, obs["segments"], none_s)
    assert not bool(res.refined)
    np.testing.assert_array_equal(np.asarray(res.x), np.asarray(x_raw))
    bad = x_raw.at[3, 1].set(jnp.nan)
    res = refine_skeleton(bad, *args_of(obs))
    assert not bool(res.refined) and np.isfinite(float(res.energy_final))
    # NaN points and segments are dropped, the rest is still used
    pts = obs["points"].at[:10].set(jnp.nan)
    segs = obs["segments"].at[:3].set(jnp.inf)
    res = refine_skeleton(x_raw, SK.edges, pts, obs["point_mask"], segs, obs["segment_mask"])
    assert bool(res.refined) and bool(jnp.all(jnp.isfinite(res.x)))
    assert int(res.num_endpoints) == 2 * (obs["segments"].shape[0] - 3)
    # seams only, no points
    res = refine_skeleton(
        x_raw, SK.edges, obs["points"], none_p, obs["segments"], obs["segment_mask"]
    )
    assert bool(res.refined) and int(res.num_omega) == 0 and bool(jnp.all(jnp.isfinite(res.x)))


def test_wrong_shapes_raise():
    obs = observation(12)
    with pytest.raises(ValueError, match="x_raw"):
        refine_skeleton(SK.template[:, :2], *args_of(obs))
    with pytest.raises(ValueError, match="point_mask"):
        refine_skeleton(
            SK.template,
            SK.edges,
            obs["points"],
            obs["point_mask"][:5],
            obs["segments"],
            obs["segment_mask"],
        )
    with pytest.raises(ValueError, match="segments"):
        refine_skeleton(
            SK.template,
            SK.edges,
            obs["points"],
            obs["point_mask"],
            obs["points"],
            obs["segment_mask"],
        )
    with pytest.raises(ValueError, match="method"):
        refine_skeleton(SK.template, *args_of(obs), method="fast")


def test_jit_vmap_and_no_recompile_for_new_weights():
    traces = []

    def f(x, pts, pm, segs, sm, params):
        traces.append(1)
        return refine_skeleton(x, SK.edges, pts, pm, segs, sm, params, num_iters=10)

    jf = jax.jit(f)
    obs = [observation(s, n_pts=64, n_seg=16) for s in range(3)]
    xs = [perturb_skeleton(jax.random.PRNGKey(20 + s), SK.template) for s in range(3)]
    keys = ("points", "point_mask", "segments", "segment_mask")
    p1 = RefineParams()
    p2 = RefineParams(
        lambda_seg=0.5, lambda_pcd=0.4, lambda_len=0.2, learning_rate=5e-4, delta=0.03
    )
    r1 = jf(xs[0], *[obs[0][k] for k in keys], p1)
    r2 = jf(xs[0], *[obs[0][k] for k in keys], p2)
    assert len(traces) == 1
    assert not np.allclose(np.asarray(r1.x), np.asarray(r2.x))
    plain = f(xs[0], *[obs[0][k] for k in keys], p1)
    np.testing.assert_allclose(np.asarray(plain.x), np.asarray(r1.x), atol=1e-6)
    batched = jax.vmap(f, in_axes=(0, 0, 0, 0, 0, None))(
        jnp.stack(xs), *[jnp.stack([o[k] for o in obs]) for k in keys], p1
    )
    for i in range(3):
        single = f(xs[i], *[obs[i][k] for k in keys], p1)
        np.testing.assert_allclose(np.asarray(batched.x[i]), np.asarray(single.x), atol=1e-5)
