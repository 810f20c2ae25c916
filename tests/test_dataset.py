"""Data sets: deterministic, resumable, checksummed shards and the batch source."""

import dataclasses
import json
import os
from pathlib import Path

import jax
import numpy as np
import pytest

from s2g_jax.sim.batches import observation_batch_fn, stored_batch_fn
from s2g_jax.sim.dataset import (
    CorruptShardError,
    Dataset,
    GenerateConfig,
    _garment_simulator,
    garments_by_split,
    generate,
    plan_shards,
)

TINY = GenerateConfig(
    counts={"train": 6, "test": 2, "unseen": 2},
    shard_size=2,
    spacing=0.08,
    free_steps=4,
    held_steps=4,
    move_steps=2,
    num_substeps=2,
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("ds"))
    generate(TINY, root, progress=False)
    return root


def test_plan_covers_counts_and_rotates_garments():
    plans = plan_shards(GenerateConfig(counts={"train": 1001, "unseen": 10}, shard_size=100))
    train = [p for p in plans if p.split == "train"]
    assert sum(p.count for p in train) == 1001 and len(train) == 11
    assert len({p.garment for p in train}) == 4
    assert {p.garment for p in plans if p.split == "unseen"} <= {"XL-short", "L-long"}
    assert len({p.index for p in plans}) == len(plans)
    with pytest.raises(ValueError, match="unknown split"):
        GenerateConfig(counts={"bogus": 3})


def test_garments_by_split_follows_the_shard_plan():
    cfg = GenerateConfig(counts={"train": 40, "test": 20, "unseen": 10}, shard_size=10)
    got = garments_by_split(cfg)
    want = {}
    for p in plan_shards(cfg):
        want.setdefault(p.split, set()).add(f"{p.size}-{'long' if p.long_sleeve else 'short'}")
    assert got == want
    assert got["train"] == {"S-short", "M-short", "L-short", "M-long"}
    assert got["test"] == {"S-short", "M-short"}  # two shards: no long sleeves
    assert got["unseen"] == {"XL-short"}


@pytest.mark.parametrize("sleeves", ["long", "short"])
def test_a_one_sleeve_data_set_plans_only_those_garments(sleeves):
    cfg = GenerateConfig(
        counts={"train": 40, "test": 20, "unseen": 10}, shard_size=10, sleeves=sleeves
    )
    got = garments_by_split(cfg)
    assert all(g.endswith("-" + sleeves) for gs in got.values() for g in gs)
    want_train = {"M-long"} if sleeves == "long" else {"S-short", "M-short", "L-short"}
    assert got["train"] == want_train
    assert got["unseen"] == ({"L-long"} if sleeves == "long" else {"XL-short"})
    assert sum(p.count for p in plan_shards(cfg) if p.split == "train") == 40
    assert cfg.to_json()["sleeves"] == sleeves


def test_configs_are_checked():
    with pytest.raises(ValueError, match="sleeves must be"):
        GenerateConfig(sleeves="sleeveless")
    with pytest.raises(ValueError, match="stored_segments must be"):
        GenerateConfig(stored_segments=0)
    assert GenerateConfig(stored_segments=96).to_json()["stored_segments"] == 96


def test_one_simulator_serves_configs_that_simulate_alike():
    # Counts, shards and seed do not change what a sample is: the traced simulator of
    # a garment is reused; any simulation setting makes another one.
    mesh, sim = _garment_simulator(TINY, "M", False)
    same = dataclasses.replace(TINY, counts={"train": 2}, shard_size=1, seed=3)
    assert _garment_simulator(same, "M", False)[1] is sim
    assert _garment_simulator(dataclasses.replace(TINY, held_steps=5), "M", False)[1] is not sim
    assert _garment_simulator(TINY, "M", True)[0].num_vertices != mesh.num_vertices


def test_an_older_manifest_reads_and_resumes_as_before(tiny, tmp_path):
    # Data sets written before `sleeves`, `stored_segments` and `distance_passes`
    # existed lack them; they had both sleeves, 64 stored segments and one pass.
    old = tmp_path / "old"
    old.mkdir()
    for f in os.listdir(tiny):
        (old / f).write_bytes((Path(tiny) / f).read_bytes())
    manifest = json.loads((old / "manifest.json").read_text())
    for k in ("sleeves", "stored_segments", "distance_passes"):
        del manifest["config"][k]
    (old / "manifest.json").write_text(json.dumps(manifest))
    ds = Dataset(str(old))
    assert ds.config["sleeves"] == "both" and ds.config["stored_segments"] == 64
    assert ds.config["distance_passes"] == 1
    before = {f: (old / f).stat().st_mtime_ns for f in os.listdir(old) if f.endswith(".npz")}
    generate(dataclasses.replace(TINY, stored_segments=64), str(old), progress=False)
    after = {f: (old / f).stat().st_mtime_ns for f in os.listdir(old) if f.endswith(".npz")}
    assert after == before  # resumed: nothing to write
    # The set stores no observations, so the budget does not change it ...
    generate(TINY, str(old), progress=False)
    # ... but another field does.
    for other in ({"seed": 1}, {"distance_passes": 2}):
        with pytest.raises(ValueError, match="different config"):
            generate(dataclasses.replace(TINY, **other), str(old), progress=False)
    with pytest.raises(ValueError, match="distance_passes must be an int >= 1"):
        dataclasses.replace(TINY, distance_passes=0)


def test_generated_shards_are_sound_and_resume_gives_the_same_bytes(tiny, tmp_path):
    ds = Dataset(tiny)
    assert ds.verify() == []
    assert len(ds.manifest["shards"]) == len(plan_shards(TINY))
    a = ds.load_shard(ds.shards("train")[0])
    assert a["x"].shape[0] == 2 and a["skeleton"].shape[1:] == (a["skeleton"].shape[1], 3)
    assert np.all(np.isfinite(a["x"]))
    # an interrupted run (2 shards, then a kill) resumed gives identical shards
    part = str(tmp_path / "part")
    generate(TINY, part, progress=False, stop_after=2)
    assert len(Dataset(part).manifest["shards"]) == 2
    generate(TINY, part, progress=False)
    full, resumed = Dataset(tiny).manifest["shards"], Dataset(part).manifest["shards"]
    assert [s["sha256"] for s in full] == [s["sha256"] for s in resumed]
    # a different config is refused, not mixed in
    with pytest.raises(ValueError, match="different config"):
        generate(
            GenerateConfig(counts={"train": 2}, shard_size=2, spacing=0.08), part, progress=False
        )


def test_corrupt_truncated_or_missing_shards_are_reported_with_their_path(tiny, tmp_path):
    root = str(tmp_path / "copy")
    os.makedirs(root)
    for f in os.listdir(tiny):
        with open(os.path.join(tiny, f), "rb") as src, open(os.path.join(root, f), "wb") as dst:
            dst.write(src.read())
    ds = Dataset(root)
    s0, s1, s2 = ds.shards("train")[:3]
    p0 = os.path.join(root, s0["file"])
    data = bytearray(open(p0, "rb").read())
    data[len(data) // 2] ^= 0xFF
    open(p0, "wb").write(bytes(data))
    p1 = os.path.join(root, s1["file"])
    open(p1, "wb").write(open(p1, "rb").read()[:100])
    os.remove(os.path.join(root, s2["file"]))
    for s, what in ((s0, "checksum"), (s1, "checksum"), (s2, "missing")):
        with pytest.raises(CorruptShardError, match=what) as e:
            ds.load_shard(s)
        assert s["file"] in str(e.value)
    assert len(ds.verify()) == 3
    with pytest.raises(CorruptShardError):
        ds.load_split("train")
    # rerunning generate rewrites exactly the bad shards
    generate(TINY, root, progress=False)
    assert Dataset(root).verify() == []
    with open(os.path.join(root, "manifest.json"), "w") as f:
        f.write("{not json")
    with pytest.raises(CorruptShardError, match="manifest"):
        Dataset(root)
    with pytest.raises(FileNotFoundError, match="s2g generate"):
        Dataset(str(tmp_path / "nothing"))


def test_batch_source_yields_finite_training_batches(tiny):
    ds = Dataset(tiny)
    fn = observation_batch_fn(ds, "train", 3, num_points=128, num_segments=16, scale=0.15, tile=8)
    b = fn(jax.random.PRNGKey(0))
    assert b["points"].shape == (3, 128, 3) and b["segments"].shape == (3, 16, 2, 3)
    assert b["x_gt"].shape[0] == 3
    for v in b.values():
        assert np.all(np.isfinite(np.asarray(v)))
    assert np.asarray(b["point_mask"]).sum() > 100
    b2 = fn(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(b["points"], b2["points"])
    assert json.loads(json.dumps(ds.config)) == ds.config


def test_stored_observations_are_served_and_their_absence_is_explained(tiny, tmp_path):
    with pytest.raises(ValueError, match="no stored observations"):
        stored_batch_fn(Dataset(tiny), "train", 2)
    root = str(tmp_path / "obs")
    # stored with a segment budget other than the default: that many slots
    cfg = GenerateConfig(
        counts={"train": 2}, shard_size=2, spacing=0.08, free_steps=2, held_steps=2,
        move_steps=0, num_substeps=1, store_observations=True, stored_segments=24,
    )  # fmt: skip
    generate(cfg, root, progress=False)
    fn = stored_batch_fn(Dataset(root), "train", 4)
    b = fn(jax.random.PRNGKey(0))
    assert b["points"].shape == (4, 2048, 3) and b["segments"].shape == (4, 24, 2, 3)
    assert b["segment_mask"].shape == (4, 24)
    assert np.asarray(b["point_mask"]).any() and np.asarray(b["segment_mask"]).any()
    assert np.all(np.isfinite(np.asarray(b["points"])))
    # a data set of one budget refuses to be resumed with another
    with pytest.raises(ValueError, match="different config"):
        generate(dataclasses.replace(cfg, stored_segments=64), root, progress=False)
