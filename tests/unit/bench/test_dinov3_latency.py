"""`oavat bench dinov3-latency` on the CPU with the smallest shape (the GPU rows need a device)."""
from __future__ import annotations

import json

import pytest

from bench import dinov3_latency


def test_it_times_the_network_and_the_descriptor_and_prints_one_json_object(capsys):
    assert dinov3_latency.main(["--arch", "s16", "--size", "32", "--candidates", "2", "--repeats", "1",
                                "--warmup", "0", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["device"] == "cpu" and res["dtype"] == "fp32"
    row = res["rows"]["s16"]
    assert row["params_m"] == pytest.approx(21.6, abs=0.2)   # ViT-S/16's shape
    assert row["size"] == 32 and row["candidates"] == 2
    assert 0 < row["forward_ms"] <= row["describe_ms"] * 5 and row["describe_hz"] > 0


def test_clear_errors_for_a_missing_device_an_unknown_shape_and_a_bad_size(capsys):
    import torch
    if not torch.cuda.is_available():
        assert dinov3_latency.main(["--device", "cuda", "--arch", "s16", "--size", "32"]) == 2
        assert "no CUDA device" in capsys.readouterr().err
    assert dinov3_latency.main(["--arch", "x99", "--size", "32"]) == 2
    assert "unknown architecture 'x99'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        dinov3_latency.main(["--size", "30"])


def test_a_user_s_checkpoint_is_timed_through_the_real_loader(tmp_path, capsys):
    import torch

    from algorithms.perception.dinov3 import DinoV3Spec, DinoV3ViT

    tiny = DinoV3ViT(DinoV3Spec(embed_dim=32, depth=2, num_heads=2, ffn_hidden=64))
    torch.save(tiny.state_dict(), tmp_path / "dinov3_tiny.pth")
    assert dinov3_latency.main(["--arch", "mine", "--weights", str(tmp_path / "dinov3_tiny.pth"), "--size", "32",
                                "--candidates", "1", "--repeats", "1", "--warmup", "0", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (name, row), = res["rows"].items()
    assert name.startswith("mine:") and row["params_m"] < 0.1
    assert dinov3_latency.main(["--weights", str(tmp_path / "missing.pth"), "--size", "32"]) == 2
