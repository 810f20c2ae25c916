"""Compare rows of separate `alignment.py` runs trial by trial.

`alignment.py` compares the rows of one run; rows that need separate runs (other
regions, another print model) are compared here, as long as every run started its
trials from the same states: the same seed, trial count, garment, mesh spacing and
cloth settings, and the same median start error (which catches runs on hardware or
code whose drapes differ); a mismatch is refused. For each row after the
first: paired and Welch t-tests of the final RMSE against the first row, how many
trials ended better, and the median per-trial difference. ``--out`` writes the rows'
per-trial finals with the runs' configs, the form of the records in
``experiments/models/``.

    python experiments/compare_runs.py --runs /tmp/board/alignment.json /tmp/print/alignment.json
    python experiments/compare_runs.py --runs a.json:M-short/global b.json:M-short/global/Full
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from _timing import parse_config  # experiments/_timing.py
from alignment import comparisons

#: config keys that must agree for two runs to share their trials' starts
SAME_STARTS = (
    "seed", "trials", "spacing", "substeps", "friction", "side_friction", "distance_passes"
)  # fmt: skip
#: the value of a key that older results do not record
DEFAULTS = {"side_friction": 1.0, "distance_passes": 1}


def load_rows(specs: list[str]) -> list[dict]:
    """One dict per ``FILE[:ROW]`` (every row of FILE without ``:ROW``): label, the
    run's config, its table entry and the per-trial finals (mm)."""
    rows = []
    for spec in specs:
        path, _, row = spec.partition(":")
        try:
            with open(path) as f:
                run = json.load(f)
            names = [row] if row else list(run["rmse_mm"])
            for name in names:
                rows.append({"label": f"{path}:{name}", "row": name, "config": run["config"],
                             "table": run["table"][name],
                             "rmse_mm": np.asarray(run["rmse_mm"][name], float)})  # fmt: skip
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(
                f"{spec}: not an alignment.py result ({type(e).__name__}: {e})"
            ) from None
    return rows


def check_same_starts(rows: list[dict]) -> None:
    """SystemExit unless every row's trials started from the first row's states."""
    ref = rows[0]
    for r in rows[1:]:
        off = [
            k
            for k in SAME_STARTS
            if r["config"].get(k, DEFAULTS.get(k)) != ref["config"].get(k, DEFAULTS.get(k))
        ]
        if r["row"].split("/")[0] != ref["row"].split("/")[0]:
            off.append("garment")
        if abs(r["table"]["start_median_mm"] - ref["table"]["start_median_mm"]) > 0.05:
            off.append("start_median_mm")
        if off:
            raise SystemExit(f"{r['label']} did not start where {ref['label']} did: {off} differ")


def compare(rows: list[dict]) -> list[dict]:
    """Per row: median, p95, and against the first row (`alignment.comparisons`: trials
    not finite in either row left out) the paired and Welch p, the median per-trial
    difference (mm) and the trials that ended better."""
    keys = [f"runs/rows/{i}" for i in range(len(rows))]
    rmse = {k: r["rmse_mm"] for k, r in zip(keys, rows, strict=True)}
    tests = {c["row"]: c for c in comparisons(rmse, {}, "0")}
    ref = rows[0]["rmse_mm"]
    out = []
    for k, r in zip(keys, rows, strict=True):
        x = r["rmse_mm"]
        c = {"row": r["label"], "median_mm": float(np.nanmedian(x)),
             "p95_mm": float(np.nanpercentile(x, 95))}  # fmt: skip
        if "paired_p" in tests[k]:
            ok = np.isfinite(x) & np.isfinite(ref)
            c |= {n: tests[k][n] for n in ("paired_p", "welch_p", "median_diff_mm")}
            c |= {"better": int(np.sum(x[ok] < ref[ok])), "trials": int(ok.sum())}
        out.append(c)
    return out


@dataclasses.dataclass(frozen=True)
class Config:
    # alignment.json files of alignment.py runs, each optionally FILE:ROW (one row)
    runs: tuple[str, ...] = ()
    out: str = ""  # write the rows' per-trial finals and the tests here (JSON)
    what: str = ""  # a sentence for --out: what the runs were


def main(cfg: Config) -> list[dict]:
    rows = load_rows(list(cfg.runs))
    if len(rows) < 2:
        raise SystemExit("give at least two rows to compare (--runs A.json B.json)")
    check_same_starts(rows)
    table = compare(rows)
    print(f"{'row':60s} {'median':>7s} {'p95':>7s} {'paired p':>9s} {'Welch p':>8s} "
          f"{'better':>7s} {'diff mm':>8s}")  # fmt: skip
    for c in table:
        rest = (f"{c['paired_p']:9.2g} {c['welch_p']:8.2g} {c['better']:3d}/{c['trials']:<3d} "
                f"{c['median_diff_mm']:8.2f}" if "paired_p" in c else "  (reference)")  # fmt: skip
        print(f"{c['row'][-60:]:60s} {c['median_mm']:7.2f} {c['p95_mm']:7.2f} {rest}")
    if cfg.out:
        doc = {"what": cfg.what, "comparisons": table,
               "runs": [{"row": r["label"], "config": r["config"], "table": r["table"],
                         "rmse_mm": r["rmse_mm"].round(3).tolist()} for r in rows]}  # fmt: skip
        with open(cfg.out, "w") as f:
            json.dump(doc, f, indent=1)
    return table


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
