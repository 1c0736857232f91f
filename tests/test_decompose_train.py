"""Training is resumable from a safetensors checkpoint and exports loadable weights."""

import json

import numpy as np
import pytest
import torch
from safetensors import safe_open

from sq2img.decompose.network import train
from sq2img.decompose.network.weights_io import DEFAULT_WEIGHTS, load_model


@pytest.fixture
def tiny_run(tmp_path):
    return [
        "--out",
        str(tmp_path),
        "--pool",
        "4",
        "--points",
        "128",
        "--samples",
        "16",
        "--batch",
        "2",
        "--threads",
        "1",
        "--checkpoint-every",
        "1",
        "--log-every",
        "1",
    ]


def test_training_resumes_and_exports(tmp_path, tiny_run, capsys):
    train.main([*tiny_run, "--steps", "2"])
    checkpoint = tmp_path / "checkpoint.safetensors"
    with safe_open(str(checkpoint), framework="pt") as handle:
        assert handle.metadata()["step"] == "2"
        assert any(key.startswith("optimiser.") for key in handle.keys())
    train.main([*tiny_run, "--steps", "3"])
    assert "resumed from" in capsys.readouterr().out
    steps = [json.loads(line)["step"] for line in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] == 3
    exported = tmp_path / "weights.safetensors"
    train.main([*tiny_run, "--steps", "3", "--export", str(exported)])
    model = load_model(exported)
    assert sum(p.numel() for p in model.parameters()) > 0


def _target_shard(folder, rng):
    """A shard like targets.py writes: views of one or two known superquadrics (no pipeline run)."""
    from sq2img.decompose.network import data

    count, n = 3, 256
    shard = {
        "points": np.zeros((count, n, 3), np.float32),
        "scale": np.zeros((count, 8, 3), np.float32),
        "exponents": np.ones((count, 8, 2), np.float32),
        "rotation": np.tile(np.eye(3, dtype=np.float32), (count, 8, 1, 1)),
        "translation": np.zeros((count, 8, 3), np.float32),
        "active": np.zeros((count, 8), bool),
        "labels": np.zeros((count, n), np.int16),
        "chamfer": np.zeros(count, np.float32),
    }
    for b in range(count):
        parts = [data._part((0.3, 0.1, 0.1), (0.5, 0.5), (-0.1, 0.0, 0.0))]
        if b:
            parts.append(data._part((0.1, 0.1, 0.2), (1.0, 1.0), (0.2, 0.0, 0.1)))
        points, _ = data.sample_object(parts, n, rng)
        shard["points"][b] = points
        for j, part in enumerate(parts):
            for key in ("scale", "exponents", "rotation", "translation"):
                shard[key][b, j] = part[key]
            shard["active"][b, j] = True
        if b:
            shard["labels"][b] = (points[:, 0] > 0.1).astype(np.int16)
    np.savez(folder / "targets_00000.npz", **shard)


def test_target_views_rotate_points_and_primitives_together(tmp_path):
    from sq2img.decompose.fit import geometry
    from sq2img.decompose.network import targets

    _target_shard(tmp_path, np.random.default_rng(0))
    batch = targets.augmented_batch(targets.load_targets(tmp_path), 4, 128, np.random.default_rng(1))
    assert batch["points"].shape == (4, 128, 3) and batch["labels"].shape == (4, 128)
    radius = batch["points"].norm(dim=-1).max(1).values
    assert torch.allclose(radius.max(), torch.tensor(0.5), atol=0.02)
    for b in range(4):  # every point still lies on the surface of the (moved) primitives
        active = batch["active"][b]
        local = geometry.to_local(batch["points"][b], batch["rotation"][b][active], batch["translation"][b][active])
        d = geometry.radial_distance(local, batch["scale"][b][active][:, None], batch["exponents"][b][active][:, None])
        assert d.min(0).values.max() < 0.01


def test_supervised_training_from_targets_runs_and_resumes(tmp_path, tiny_run):
    _target_shard(tmp_path, np.random.default_rng(0))
    argv = [*tiny_run, "--targets", str(tmp_path), "--init-weights", str(DEFAULT_WEIGHTS)]
    train.main([*argv, "--steps", "2"])
    train.main([*argv, "--steps", "3"])
    records = [json.loads(line) for line in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [1, 2, 3]
    assert all(np.isfinite(r["sup_params"]) and r["views"] == 3 for r in records)


def test_generator_targets_are_exact_decompositions():
    """The generator's parts explain every point of their object, also in partial, noisy views."""
    from sq2img.decompose.fit import geometry
    from sq2img.decompose.network import targets

    pool = targets.generator_targets(6, 512, seed=3)
    assert pool["active"].any(1).all() and (pool["active"].sum(1) <= targets.WIDTH).all()
    assert np.abs(pool["points"]).max() <= 0.5 + 1e-5
    batch = targets.augmented_batch(pool, 6, 256, np.random.default_rng(2), partial_prob=1.0)
    for b in range(6):
        active = batch["active"][b]
        assert active[batch["labels"][b]].all()  # no point belongs to a dropped primitive
        local = geometry.to_local(batch["points"][b], batch["rotation"][b], batch["translation"][b])
        d = geometry.radial_distance(local, batch["scale"][b][:, None], batch["exponents"][b][:, None])
        own = d.gather(0, batch["labels"][b][None])[0]  # distance to the point's own part
        assert own.max() < 0.01


def test_training_on_generator_targets_runs(tmp_path, tiny_run):
    train.main([*tiny_run, "--generator-targets", "3", "--steps", "2", "--init-weights", str(DEFAULT_WEIGHTS)])
    records = [json.loads(line) for line in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [1, 2] and all(np.isfinite(r["sup_assign"]) for r in records)
    with pytest.raises(SystemExit, match="choose one"):
        train.main([*tiny_run, "--generator-targets", "3", "--targets", str(tmp_path), "--steps", "3"])
