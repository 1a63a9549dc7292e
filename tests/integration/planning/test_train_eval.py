"""Tiny training runs (loss falls, resume continues) and the evaluation CLI's JSON output."""
import json

import numpy as np
import pytest
import torch

from algorithms.planning.model import PlannerModelConfig
from algorithms.planning.planner import DiffusionPlanner
from bench.planner import eval as planner_eval
from bench.planner.train import TrainConfig, train

TINY = PlannerModelConfig(down_dims=(32, 64), image_channels=(8, 16, 16, 16), step_embed_dim=32, image_embed_dim=64,
                          box_embed_dim=32, num_inference_steps=4)


def test_tiny_overfit_loss_falls(small_dataset, tmp_path):
    root, _ = small_dataset
    cfg = TrainConfig(data=str(root), out=str(tmp_path), model=TINY, epochs=1, max_steps=150, batch_size=16, val_every=1000,
                      lr=2e-3, warmup_steps=10, train_limit=16, val_limit=4, log_every=10, flip=False, threads=1)
    hist = train(cfg, progress=lambda s: None)
    losses = hist["loss"]
    assert len(losses) == 15
    assert losses[-1] < 0.5 * losses[0], losses
    assert (tmp_path / "best.pt").exists() and (tmp_path / "loss.png").stat().st_size > 1000


def test_training_with_the_clearance_penalty_logs_it_and_validates_it(small_dataset, tmp_path):
    root, _ = small_dataset
    cfg = TrainConfig(data=str(root), out=str(tmp_path), model=TINY, epochs=2, batch_size=8, train_limit=16, val_limit=4,
                      log_every=1, threads=1, clearance_weight=5.0)
    hist = train(cfg, progress=lambda s: None)
    assert len(hist["clearance"]) == len(hist["loss"]) == 4
    assert all(np.isfinite(v) and v >= 0 for v in hist["clearance"])
    assert max(hist["clearance"]) > 0          # an untrained model's paths do run into obstacles
    assert len(hist["val_clearance"]) == 2 and all(np.isfinite(hist["val_clearance"]))
    assert hist["config"]["clearance_weight"] == 5.0
    assert DiffusionPlanner.load(tmp_path / "best.pt").uses_box is True


def test_fine_tuning_from_a_checkpoint_with_extra_samples(small_dataset, tmp_path, capsys):
    """``init`` starts from a checkpoint's weights (and keeps its architecture); ``extra`` samples
    join the training split ``extra_repeat`` times; files that do not fit are clear errors."""
    root, _ = small_dataset
    common = dict(data=str(root), batch_size=8, train_limit=16, val_limit=4, log_every=1, threads=1)
    train(TrainConfig(out=str(tmp_path / "base"), model=TINY, epochs=1, **common), progress=lambda s: None)
    from bench.planner.dataset import load_arrays
    tr = load_arrays(root, "train")
    np.savez_compressed(tmp_path / "extra.npz", image=tr["image"][:3], box=tr["box"][:3], traj=tr["traj"][:3])
    lines: list[str] = []
    hist = train(TrainConfig(out=str(tmp_path / "tuned"), epochs=1, init=str(tmp_path / "base" / "best.pt"),
                             extra=(str(tmp_path / "extra.npz"),), extra_repeat=8, **common), progress=lines.append)
    assert any("initialised from" in s for s in lines) and any("3 extra samples x 8" in s for s in lines)
    assert hist["step"] == [1, 2, 3, 4, 5]          # (16 + 24) samples / batch 8
    assert hist["config"]["model"] == TINY.to_dict()  # the checkpoint's architecture, not the default
    assert hist["loss"][0] < 1.0                      # starts trained, not from random weights
    np.savez_compressed(tmp_path / "wrong.npz", image=tr["image"][:3, :60], box=tr["box"][:3], traj=tr["traj"][:3])
    from bench.planner.train import main as train_main
    assert train_main(["--data", str(root), "--out", str(tmp_path / "x"), "--extra", str(tmp_path / "wrong.npz"),
                       "--init", str(tmp_path / "base" / "best.pt"), "--train-limit", "16", "--threads", "1"]) == 2
    assert "do not fit" in capsys.readouterr().err
    assert train_main(["--data", str(root), "--out", str(tmp_path / "y"), "--nobox",
                       "--init", str(tmp_path / "base" / "best.pt"), "--threads", "1"]) == 2
    assert "use_box=True" in capsys.readouterr().err


class _Interrupted(Exception):
    pass


def _interrupt_in_epoch_2(line: str) -> None:
    if line.startswith("epoch 2/"):   # after epoch 1's checkpoint, during epoch 2's first step
        raise _Interrupted(line)


def _weights(path):
    from algorithms.planning.checkpoint import load_checkpoint
    return load_checkpoint(path)[0].state_dict()


def test_resume_and_eval_json(small_dataset, tmp_path, capsys):
    root, _ = small_dataset
    common = dict(data=str(root), model=TINY, batch_size=8, train_limit=16, val_limit=4, log_every=1, threads=1)
    with pytest.raises(_Interrupted):
        train(TrainConfig(out=str(tmp_path / "full"), epochs=2, **common), progress=_interrupt_in_epoch_2)
    hist = train(TrainConfig(out=str(tmp_path / "full"), epochs=2, resume=True, **common), progress=lambda s: None)
    assert hist["step"] == [1, 2, 3, 4] and len(hist["val_loss"]) == 2  # epoch 2 continued from epoch 1
    # the resumed run ends where an uninterrupted one does: the same noise, schedule and EMA
    train(TrainConfig(out=str(tmp_path / "whole"), epochs=2, **common), progress=lambda s: None)
    resumed, whole = _weights(tmp_path / "full" / "last.pt"), _weights(tmp_path / "whole" / "last.pt")
    assert all(torch.equal(resumed[k], whole[k]) for k in whole)
    # a resume with another schedule, or from a checkpoint without training state, is refused
    with pytest.raises(ValueError, match="epochs=2"):
        train(TrainConfig(out=str(tmp_path / "full"), epochs=4, resume=True, **common), progress=lambda s: None)
    (tmp_path / "exported").mkdir()
    (tmp_path / "exported" / "last.pt").write_bytes((tmp_path / "whole" / "best.pt").read_bytes())
    with pytest.raises(ValueError, match="no training state"):
        train(TrainConfig(out=str(tmp_path / "exported"), epochs=2, resume=True, **common), progress=lambda s: None)
    with pytest.raises(ValueError, match="max_steps"):
        TrainConfig(data=str(root), out=str(tmp_path / "x"), max_steps=0)
    nobox = PlannerModelConfig(**{**TINY.to_dict(), "use_box": False})
    train(TrainConfig(out=str(tmp_path / "nobox"), epochs=1, **{**common, "model": nobox}), progress=lambda s: None)
    assert DiffusionPlanner.load(tmp_path / "nobox" / "best.pt").uses_box is False

    rc = planner_eval.main(["--data", str(root), "--full", str(tmp_path / "full" / "best.pt"),
                            "--nobox", str(tmp_path / "nobox" / "best.pt"), "--split", "all", "--limit", "12",
                            "--plots", str(tmp_path / "plots"), "--render", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["info"]["split"] == "all" and res["info"]["n_samples"] == 12   # every split's samples
    assert set(res["full"]["by_look"]) == {"default", "randomized"}
    for name in ("full", "nobox", "straight"):
        assert set(res[name]) >= {"ade", "fde", "collision_rate", "visible_at_end"}
        assert all(np.isfinite(res[name][k]) for k in ("ade", "fde", "collision_rate", "visible_at_end"))
    assert res["expert"]["ade"] == 0.0 and res["expert"]["collision_rate"] == 0.0
    assert res["expert"]["visible_at_end"] == 1.0
    assert res["expert"]["visible_at_end_render"] >= 0.75  # grid line of sight mostly agrees with the renderer
    assert res["latency_ms"] > 0
    assert res["info"]["ddim_steps"] == TINY.num_inference_steps   # the checkpoint's own, not None
    assert (tmp_path / "plots" / "paths.png").stat().st_size > 1000

    # both diffusion variants guided off the shipped critic's predicted obstacles while sampling
    from bench.trackers import planner_checkpoint
    rc = planner_eval.main(["--data", str(root), "--full", str(tmp_path / "full" / "best.pt"),
                            "--nobox", str(tmp_path / "nobox" / "best.pt"), "--split", "train", "--limit", "6",
                            "--samples", "3", "--critic", str(planner_checkpoint("freespace")),
                            "--guidance", "0.15x2", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["info"]["guidance"] == {"step_m2": 0.15, "iterations": 2}
    assert all(np.isfinite(res[name]["ade"]) for name in ("full", "nobox"))
    with pytest.raises(SystemExit):
        planner_eval.main(["--data", str(root), "--guidance", "0.15xtwo"])
    assert "--guidance must be STEP or STEPxITERATIONS" in capsys.readouterr().err


def test_box_noise_moves_the_training_conditions_only_and_is_checked(small_dataset, tmp_path):
    from bench.planner.train import _jitter_boxes
    box = torch.tensor([[0.5, 0.6, 0.1, 0.3]] * 4000)
    out = _jitter_boxes(box, (0.2, 0.03, 0.3), np.random.default_rng(0)).numpy()
    assert np.std(out[:, 0]) == pytest.approx(0.2, rel=0.05) and np.std(out[:, 1]) == pytest.approx(0.03, rel=0.05)
    assert np.std(np.log(out[:, 3] / 0.3)) == pytest.approx(0.3, rel=0.05)
    np.testing.assert_allclose(out[:, 2] / 0.1, out[:, 3] / 0.3, rtol=1e-5)   # the box keeps its aspect
    root, _ = small_dataset
    common = dict(data=str(root), model=TINY, epochs=1, batch_size=8, train_limit=16, val_limit=4, log_every=1,
                  threads=1)
    clean = train(TrainConfig(out=str(tmp_path / "clean"), **common), progress=lambda s: None)
    noisy = train(TrainConfig(out=str(tmp_path / "noisy"), box_noise=(0.2, 0.03, 0.3), **common),
                  progress=lambda s: None)
    assert tuple(noisy["config"]["box_noise"]) == (0.2, 0.03, 0.3)
    assert noisy["loss"] != clean["loss"]              # the conditions moved ...
    assert noisy["val_loss"] != clean["val_loss"]      # ... and so did the weights validated on exact boxes
    with pytest.raises(ValueError, match="box_noise"):
        TrainConfig(data=str(root), out=str(tmp_path / "x"), box_noise=(-0.1, 0.0, 0.0))
