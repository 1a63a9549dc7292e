"""Checkpoint save/load round trip and clear errors for missing or corrupt files."""
import pytest
import torch

from algorithms.planning.checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint
from algorithms.planning.model import PlannerModelConfig, TrajectoryDiffusion
from algorithms.planning.planner import DiffusionPlanner

TINY = PlannerModelConfig(down_dims=(16, 32), image_channels=(8, 8, 16, 16), step_embed_dim=16, image_embed_dim=32,
                          box_embed_dim=16, num_inference_steps=4)


def test_round_trip_same_outputs(tmp_path):
    torch.manual_seed(0)
    m = TrajectoryDiffusion(TINY).eval()
    p = tmp_path / "ck.pt"
    save_checkpoint(p, m, meta={"note": "x"})
    m2, blob = load_checkpoint(p)
    assert blob["config"] == TINY and blob["meta"] == {"note": "x"}
    img = torch.randint(0, 256, (2, 120, 160, 3), dtype=torch.uint8)
    box = torch.rand(2, 4)
    a = m.sample(img, box, 4, torch.Generator().manual_seed(1))
    b = m2.sample(img, box, 4, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    assert DiffusionPlanner.load(p).num_steps == 4
    # loadable with plain torch.load(weights_only=True): no pickled objects inside
    assert isinstance(torch.load(p, weights_only=True), dict)


def test_missing_checkpoint(tmp_path):
    p = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="does not exist") as ei:
        DiffusionPlanner.load(p)
    assert ei.value.path == str(p)


def test_corrupt_checkpoint(tmp_path):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="garbage.pt") as ei:
        load_checkpoint(garbage)
    assert "torch.load" in ei.value.reason
    good = tmp_path / "good.pt"
    save_checkpoint(good, TrajectoryDiffusion(TINY))
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="trunc.pt"):
        load_checkpoint(trunc)


def test_wrong_content(tmp_path):
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not an oavat-planner checkpoint"):
        read_checkpoint(other)
    mismatch = tmp_path / "mismatch.pt"
    save_checkpoint(mismatch, TrajectoryDiffusion(TINY))
    blob = torch.load(mismatch, weights_only=True)
    blob["model"].pop(next(iter(blob["model"])))
    torch.save(blob, mismatch)
    with pytest.raises(CheckpointError, match="weights do not match"):
        load_checkpoint(mismatch)
    with pytest.raises(CheckpointError, match="not a regular file"):
        load_checkpoint(tmp_path)


def test_export_keeps_inference_weights_in_half_precision(tmp_path):
    from bench.planner.export import export

    m = TrajectoryDiffusion(TINY)
    src, dst = tmp_path / "best.pt", tmp_path / "ship.pt"
    save_checkpoint(src, m, train_state={"step": 3}, meta={"seed": 0})
    log = tmp_path / "train.log"
    log.write_text("epoch 1 loss 0.5\nepoch 2 loss 0.4\n")
    export(src, dst, command="oavat planner train ...", log=log)
    blob = read_checkpoint(dst)
    assert blob["train_state"] is None
    assert all(v.dtype == torch.float16 for v in blob["model"].values() if v.is_floating_point())
    assert blob["meta"]["seed"] == 0 and blob["meta"]["train_command"].startswith("oavat planner train")
    assert blob["meta"]["train_log_tail"][-1] == "epoch 2 loss 0.4"
    assert dst.stat().st_size < 0.7 * src.stat().st_size
    loaded, _ = load_checkpoint(dst)
    for (k, a), (_, b) in zip(m.state_dict().items(), loaded.state_dict().items()):
        assert b.dtype == a.dtype, k  # cast back to the model's dtype on load
        torch.testing.assert_close(b, a, atol=2e-3, rtol=2e-3)


def test_export_can_re_stamp_the_default_ddim_steps_in_place(tmp_path):
    from bench.planner.export import export

    m = TrajectoryDiffusion(TINY)
    path = tmp_path / "ship.pt"
    save_checkpoint(path, m, meta={"seed": 0})
    export(path, path)
    weights = read_checkpoint(path)["model"]
    export(path, path, ddim_steps=2)
    blob = read_checkpoint(path)
    assert blob["config"].num_inference_steps == 2 and blob["config"].horizon == TINY.horizon
    assert blob["meta"]["ddim_steps_changes"] == [{"from": TINY.num_inference_steps, "to": 2}]
    assert blob["meta"]["seed"] == 0
    for k, v in weights.items():
        assert torch.equal(blob["model"][k], v), k   # the weights are untouched
    with pytest.raises(ValueError, match="num_inference_steps"):
        export(path, path, ddim_steps=0)
    assert read_checkpoint(path)["config"].num_inference_steps == 2   # a refused change writes nothing
