"""Every experiment script imports and explains itself (`--help`), so that a change in
the library that breaks one is caught here, not when someone next runs it."""

import contextlib
import io
import pathlib
import runpy
import sys

import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"
SCRIPTS = sorted(p for p in EXPERIMENTS.glob("*.py") if not p.name.startswith("_"))


def test_every_script_is_listed():
    assert len(SCRIPTS) >= 15, [p.name for p in SCRIPTS]


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_help(script, monkeypatch):
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    monkeypatch.syspath_prepend(str(EXPERIMENTS))  # the scripts import _timing
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(script), run_name="__main__")
    assert exit_info.value.code in (0, None)
    text = out.getvalue()  # mujoco.mjx may print a line about warp on first import
    assert "usage:" in text, text[:200]
    text = text[text.index("usage:") :]
    assert "--" in text and len(text.splitlines()) > 3  # options, explained


def test_device_time_reads_device_tracks_only_and_groups_calls_by_gaps(monkeypatch):
    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import _timing

    trace = {
        "traceEvents": [
            {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
            {"ph": "M", "name": "process_name", "pid": 7, "args": {"name": "/device:GPU:0"}},
            {"ph": "X", "pid": 1, "ts": 0.0, "dur": 500.0},  # host: not counted
            {"ph": "X", "pid": 7, "ts": 1012.0, "dur": 5.0},
            {"ph": "X", "pid": 7, "ts": 1000.0, "dur": 10.0},  # out of order on purpose
            {"ph": "X", "pid": 7, "ts": 1020.0, "dur": 3.0},
            {"ph": "X", "pid": 7, "ts": 3000.0, "dur": 7.0},  # a gap: the next call
            {"ph": "i", "pid": 7, "ts": 3001.0},  # an instant, no duration
        ]
    }
    events = _timing.device_events(trace)
    assert events == [(1000.0, 10.0), (1012.0, 5.0), (1020.0, 3.0), (3000.0, 7.0)]
    assert _timing.per_call(events) == [(18.0, 23.0), (7.0, 7.0)]
    assert _timing.per_call(events, gap_us=5000.0) == [(25.0, 2007.0)]
    assert _timing.per_call([]) == []
    # a CPU-only machine: the trace has no device track
    import gzip
    import json

    import jax
    import jax.numpy as jnp

    f = jax.jit(lambda x: x + 1)
    if jax.default_backend() == "cpu":
        assert _timing.device_time(f, jnp.ones(3), repeats=2) == (None, 0)

    # a GPU-like trace, written where the profiler writes its Perfetto file: the busy
    # time is every device event's duration, summed, per call
    @contextlib.contextmanager
    def fake_trace(folder, create_perfetto_trace=False):
        yield
        path = pathlib.Path(folder, "plugins", "profile", "run", "perfetto_trace.json.gz")
        path.parent.mkdir(parents=True)
        with gzip.open(path, "wt") as fh:
            json.dump(trace, fh)

    monkeypatch.setattr(jax.profiler, "trace", fake_trace)
    busy, calls = _timing.device_time(f, jnp.ones(3), repeats=2)
    assert calls == 2 and abs(busy - 25e-6 / 2) < 1e-12

    def broken_trace(folder, create_perfetto_trace=False):
        raise RuntimeError("no profiler on this machine")

    monkeypatch.setattr(jax.profiler, "trace", broken_trace)
    assert _timing.device_time(f, jnp.ones(3), repeats=2) == (None, 0)


@pytest.mark.parametrize("depth", [1, 2, 4, 10])
def test_stream_time_keeps_at_most_depth_in_flight_and_finishes_every_frame(monkeypatch, depth):
    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import _timing

    log, in_flight, most = [], set(), [0]

    def submit(i):
        in_flight.add(i)
        most[0] = max(most[0], len(in_flight))
        log.append(("submit", i))
        return i

    def finish(i):
        in_flight.remove(i)
        log.append(("finish", i))

    frames = [(i,) for i in range(7)]
    t = _timing.stream_time(submit, finish, frames, depth, rounds=2)
    assert t >= 0.0 and not in_flight
    assert most[0] == min(depth, len(frames))
    one_round = log[: 2 * len(frames)]
    assert [i for k, i in one_round if k == "finish"] == list(range(7))  # oldest first
    if depth == 1:  # each frame is waited for before the next is sent
        assert one_round == [(k, i) for i in range(7) for k in ("submit", "finish")]
    assert len(log) == 3 * 2 * len(frames)  # warm-up and two rounds
    with pytest.raises(ValueError, match="depth"):
        _timing.stream_time(submit, finish, frames, 0)
    with pytest.raises(ValueError, match="frame"):
        _timing.stream_time(submit, finish, [], 2)


def test_alignment_compares_each_row_with_its_groups_reference(monkeypatch):
    import numpy as np
    import scipy.stats

    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import alignment

    rng = np.random.default_rng(0)
    full, wos, truth = rng.normal(18, 5, 12), rng.normal(20, 5, 12), rng.normal(24, 5, 12)
    wos[3] = np.nan  # a failed trial: left out of its pair only
    err = rng.normal(20, 3, 12)
    rmse = {"M/global": truth.tolist(), "M/global/Full": full.tolist(),
            "M/global/W/o S": wos.tolist(), "M/hier/Full": (full + 9).tolist()}  # fmt: skip
    est = {"M/global/Full": err.tolist(), "M/global/W/o S": err.tolist()}
    rows = {r["row"]: r for r in alignment.comparisons(rmse, est, "Full")}
    assert {r["reference"] for r in rows.values()} == {"M/global/Full", "M/hier/Full"}
    ok = np.isfinite(wos)
    r = rows["M/global/W/o S"]  # a label with "/" in it stays in its group
    want = scipy.stats.ttest_ind(wos[ok], full[ok], equal_var=False).pvalue
    assert np.isclose(r["welch_p"], want, rtol=1e-6)
    assert np.isclose(r["paired_p"], scipy.stats.ttest_rel(wos[ok], full[ok]).pvalue, rtol=1e-6)
    assert np.isclose(r["median_diff_mm"], np.median(wos[ok] - full[ok]))
    rho = scipy.stats.spearmanr(err[ok], wos[ok]).statistic
    assert np.isclose(r["spearman_est_final"], rho)
    assert "welch_p" not in rows["M/global/Full"]  # the reference itself
    assert "spearman_est_final" not in rows["M/global"]  # truth: no estimate error
    # no reference label given: the first row of each group
    first = {r["row"]: r["reference"] for r in alignment.comparisons(rmse, est, "")}
    assert first["M/global/W/o S"] == "M/global" and first["M/hier/Full"] == "M/hier/Full"
    by_label = {r["row"]: r["reference"] for r in alignment.comparisons(rmse, est, "W/o S")}
    assert by_label["M/global/Full"] == "M/global/W/o S"


def test_compare_runs_pairs_rows_of_separate_runs_and_refuses_other_starts(monkeypatch, tmp_path):
    import json

    import numpy as np
    import scipy.stats

    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import compare_runs

    rng = np.random.default_rng(1)
    board, printed = rng.normal(22, 4, 10), rng.normal(12, 4, 10)
    printed[4] = np.nan  # a failed trial: left out of the pair

    def run(name, rows, **config):
        cfg = {"seed": 0, "trials": 10, "spacing": 0.04, "substeps": 8, "friction": 0.4}
        doc = {
            "config": cfg | config,
            "table": {k: {"start_median_mm": 40.0} for k in rows},
            "rmse_mm": {k: [None if np.isnan(v) else v for v in x] for k, x in rows.items()},
        }
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(doc))
        return str(path)

    a = run("board", {"M-short/global": board.tolist()})
    b = run("print", {"M-short/global": printed.tolist(), "M-short/global/Full": board.tolist()})
    out = tmp_path / "cmp.json"
    cfg = compare_runs.Config(runs=(a, b + ":M-short/global"), out=str(out), what="test")
    ref, row = compare_runs.main(cfg)
    ok = np.isfinite(printed)
    assert "paired_p" not in ref
    assert np.isclose(row["paired_p"], scipy.stats.ttest_rel(printed[ok], board[ok]).pvalue)
    assert np.isclose(row["welch_p"], scipy.stats.ttest_ind(printed[ok], board[ok],
                                                          equal_var=False).pvalue)  # fmt: skip
    assert row["better"] == int(np.sum(printed[ok] < board[ok])) and row["trials"] == 9
    assert np.isclose(row["median_diff_mm"], np.median(printed[ok] - board[ok]))
    assert len(json.loads(out.read_text())["runs"]) == 2
    assert len(compare_runs.main(compare_runs.Config(runs=(a, b)))) == 3  # every row of b
    # a run that does not record its passes had one; four passes dress other starts
    one = run("one", {"M-short/global": board.tolist()}, distance_passes=1)
    assert len(compare_runs.main(compare_runs.Config(runs=(a, one)))) == 2
    stiff = run("stiff", {"M-short/global": board.tolist()}, distance_passes=4)
    for bad, says in [(run("seed", {"M-short/global": board.tolist()}, seed=1), "seed"),
                      (stiff, "distance_passes"),
                      (run("size", {"L-short/global": board.tolist()}), "garment"),
                      (str(tmp_path / "none.json"), "not an alignment.py result")]:  # fmt: skip
        with pytest.raises(SystemExit, match=says):
            compare_runs.main(compare_runs.Config(runs=(a, bad)))
    with pytest.raises(SystemExit, match="at least two"):
        compare_runs.main(compare_runs.Config(runs=(a,)))


def test_print_floor_finds_the_print_area_and_its_long_edges(monkeypatch):
    """`print_floor.py`'s helpers on the flat pattern: the print area holds the marks'
    faces, every edge at rest is reported at zero elongation, and moving one print
    vertex lengthens edges inside the area (and off every board face)."""
    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import numpy as np
    import print_floor

    from s2g_jax.sim import tshirt_mesh
    from s2g_jax.sim.cloth import ClothParams, build_cloth

    mesh = tshirt_mesh("M", spacing=0.08)
    inside = print_floor.print_area(mesh)
    assert inside.any() and np.all(mesh.layer[inside] == 0)
    cloth = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
    x = np.c_[mesh.flat, np.full(len(mesh.flat), 0.003)].astype(np.float32)
    params = ClothParams()
    rest = print_floor.edge_report(cloth, params, x, inside)
    assert abs(rest["print_edges_max"]) < 1e-5 and rest["edges_over_20pc"] == 0
    v = int(np.flatnonzero(inside)[0])
    x[v, :2] += 0.5 * 0.08  # half an edge length
    moved = print_floor.edge_report(cloth, params, x, inside)
    assert moved["mesh_edges_max"] > 0.2 and moved["edges_over_20pc"] >= 1
    assert moved["share_on_a_side_face"] == 0.0  # the shirt lies flat, on no side face


def test_print_floor_history_report(monkeypatch):
    """`print_floor.history_report`: per-tick medians at every 4th tick and the last,
    and the rank correlations of moves, grasp path and print travel with the final
    floor against scipy; none without spread."""
    import numpy as np
    from scipy import stats

    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import print_floor

    rng = np.random.default_rng(0)
    floor = rng.uniform(0.001, 0.005, (7, 10))
    sx = rng.uniform(0.99, 1.03, (7, 10))
    hist = {
        "floor": floor,
        "stretch_x": sx,
        "moves": rng.integers(1, 20, 7),
        "hem_path_x": rng.uniform(0.0, 0.05, 7),
        "print_travel": rng.uniform(0, 0.03, 7),
    }
    h = print_floor.history_report(hist)
    assert h["ticks"] == [4, 8, 10]
    np.testing.assert_allclose(h["floor_mm"], 1e3 * np.median(floor[:, [3, 7, 9]], axis=0))
    np.testing.assert_allclose(h["stretch_x"], np.median(sx[:, [3, 7, 9]], axis=0))
    np.testing.assert_allclose(h["print_travel_mm"], 1e3 * hist["print_travel"], atol=0.006)
    for k in ("moves", "hem_path_x", "print_travel"):
        want = stats.spearmanr(hist[k], floor[:, -1])
        np.testing.assert_allclose(h[f"rho_{k}_floor"], want.statistic, rtol=1e-6)
        np.testing.assert_allclose(h[f"rho_{k}_p"], want.pvalue, rtol=1e-4)
    same = print_floor.history_report({**hist, "moves": 0 * hist["moves"]})
    assert same["rho_moves_floor"] is None and same["moves"] == [0] * 7
    assert same["rho_print_travel_floor"] is not None
    floor[0, -1] = np.nan  # a failed trial drops out of the correlations
    h = print_floor.history_report(hist)
    for k in ("moves", "print_travel"):
        want = stats.spearmanr(hist[k][1:], floor[1:, -1])
        np.testing.assert_allclose(h[f"rho_{k}_floor"], want.statistic, rtol=1e-6)
    np.testing.assert_allclose(h["floor_mm"][-1], 1e3 * np.median(floor[1:, -1]))


def test_print_response_reads_moves_and_picks_each_moves_axis(monkeypatch):
    import numpy as np

    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import print_response

    m = print_response.parse_moves("-10,0,0; 0,0,2.3")
    np.testing.assert_allclose(m, [[-0.01, 0, 0], [0, 0, np.radians(2.3)]], rtol=1e-6)
    answers = np.array([[-0.0034, 0.001, 0.0], [0.0, 0.0, np.radians(0.16)]])
    ratio = print_response.transmission(m, answers)
    assert ratio == pytest.approx([0.34, 0.16 / 2.3], rel=1e-5)
    assert print_response.transmission(np.zeros((1, 3), np.float32), np.ones((1, 3))) == [None]
    assert print_response.transmission(m[:1], np.full((1, 3), np.nan)) == [None]
    for bad in ("", "1,2", "a,b,c"):
        with pytest.raises((SystemExit, ValueError)):
            print_response.parse_moves(bad)
    seqs = print_response.parse_sequences("-10,0,0|3,0,0; 0,10,0")
    assert seqs.shape == (2, 2, 3)  # the shorter one padded with a pause
    np.testing.assert_allclose(seqs[0], [[-0.01, 0, 0], [0.003, 0, 0]], rtol=1e-6)
    np.testing.assert_allclose(seqs[1], [[0, 0.01, 0], [0, 0, 0]], rtol=1e-6)
    for bad in ("", ";", "1,2|3,4,5"):
        with pytest.raises((SystemExit, ValueError)):
            print_response.parse_sequences(bad)


def test_start_classes_splits_trials_by_the_starts_sign_and_reads_every_record(
    monkeypatch, tmp_path
):
    monkeypatch.syspath_prepend(str(EXPERIMENTS))
    import json

    import numpy as np
    import start_classes

    from s2g_jax.sim.closed_loop import trial_starts

    o = np.asarray(trial_starts(0, 40)[0])
    same = np.sign(o[:, 1]) == np.sign(o[:, 2])
    rmse = np.where(same, 9.0, 1.0) + 0.01 * np.arange(40)  # the one-sign starts end worse
    record = tmp_path / "record.json"
    record.write_text(json.dumps({"runs": {"a": {"per_trial": {"rmse_mm": rmse.tolist()}}}}))
    floor = tmp_path / "print_floor.json"
    report = {f"trial {i}": {"rmse_mm": float(x)} for i, x in enumerate(rmse[::-1])}
    floor.write_text(json.dumps({"report": report}))
    table = start_classes.main(start_classes.Config(records=(f"{record}:a", str(floor))))
    row = table["a"]
    assert row["same sign"]["trials"] == int(same.sum()) and 0 < same.sum() < 40
    assert row["same sign"]["median_mm"] > 9.0 and row["opposite signs"]["median_mm"] < 1.5
    assert row["opposite signs"]["under_2mm"] == 1.0 and row["same sign"]["under_4mm"] == 0.0
    assert row["mann_whitney_p"] < 1e-4 and row["spearman_rho"] > 0
    assert str(floor) in table  # the reversed run is read as its own
    # by start size: a start at the range's edge on one axis is 1, half-way in is 0.5
    sizes = start_classes.start_sizes(np.array([[0.03, 0.0, 0.0], [0.0, -0.01, 0.03]]))
    np.testing.assert_allclose(sizes, [1.0, 0.5])
    by_size = row["by_start_size"]
    counts = [by_size[f"{lim:g}"]["trials"] for lim in start_classes.SIZE_LIMITS]
    assert counts[0] == 40 and counts == sorted(counts, reverse=True) and counts[-1] > 0
    inner = np.all(np.abs(o) <= 0.5 * np.array([0.03, 0.02, 0.06]), axis=1)  # half the range
    assert by_size["0.5"]["median_mm"] == pytest.approx(np.median(rmse[inner]))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"runs": {"a": {"per_trial": {}}}}))
    with pytest.raises(SystemExit, match="no per-trial RMSE"):
        start_classes.final_rmse(str(bad))
    with pytest.raises(SystemExit, match="no run"):
        start_classes.final_rmse(f"{record}:b")
    # a run of another seed started elsewhere: refused, with the flag to pass
    other = tmp_path / "seed3.json"
    other.write_text(json.dumps({"config": {"seed": 3}, "report": report}))
    with pytest.raises(SystemExit, match="pass --seed 3"):
        start_classes.main(start_classes.Config(records=(str(other),)))
    assert start_classes.main(start_classes.Config(records=(str(other),), seed=3))
    # a run that ends 0.5 mm above each start's coupled floor follows it exactly
    floors = start_classes.coupled_floors(o, "M-short", 0.17)
    assert floors.shape == (40,) and np.all(floors >= 0)
    tracked = tmp_path / "tracked.json"
    tracked.write_text(
        json.dumps({"runs": {"t": {"per_trial": {"rmse_mm": (floors + 0.5).tolist()}}}})
    )
    row = start_classes.main(start_classes.Config(records=(str(tracked),)))["t"]
    assert row["floor_rho"] > 0.999 and abs(row["final_minus_floor_median_mm"] - 0.5) < 1e-6
    # with no coupling the travel takes y out and the turn is left: r |angle|
    flat = start_classes.coupled_floors(o, "M-short", 0.0)
    np.testing.assert_allclose(flat / np.abs(o[:, 2]), 113.137, rtol=1e-4)
