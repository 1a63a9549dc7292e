"""DINOv3 loader on a tiny randomly initialised model built and saved here."""

import numpy as np
import pytest
import torch

from algorithms.perception.descriptor import Dinov3Descriptor
from algorithms.perception.dinov3 import DinoV3Spec, DinoV3ViT, load_dinov3, spec_from_state_dict
from algorithms.types import Candidate

TINY = DinoV3Spec(embed_dim=32, depth=2, num_heads=2, patch_size=16, n_storage_tokens=4, ffn_hidden=64)

# Key names of the official DinoVisionTransformer (dinov3/models/vision_transformer.py, ViT-S/16 config).
OFFICIAL_KEYS = {
    "cls_token", "storage_tokens", "mask_token", "patch_embed.proj.weight", "patch_embed.proj.bias",
    "rope_embed.periods", "norm.weight", "norm.bias",
    "blocks.0.norm1.weight", "blocks.0.norm1.bias", "blocks.0.attn.qkv.weight", "blocks.0.attn.qkv.bias",
    "blocks.0.attn.qkv.bias_mask", "blocks.0.attn.proj.weight", "blocks.0.attn.proj.bias",
    "blocks.0.ls1.gamma", "blocks.0.norm2.weight", "blocks.0.norm2.bias", "blocks.0.mlp.fc1.weight",
    "blocks.0.mlp.fc1.bias", "blocks.0.mlp.fc2.weight", "blocks.0.mlp.fc2.bias", "blocks.0.ls2.gamma",
}


def _random_model(seed=0):
    torch.manual_seed(seed)
    m = DinoV3ViT(TINY)
    with torch.no_grad():
        for name, p in m.named_parameters():
            p.normal_(0, 0.2 if "gamma" not in name else 0.5)
    return m.eval()


def test_state_dict_uses_official_key_names():
    keys = set(_random_model().state_dict())
    assert OFFICIAL_KEYS <= keys
    expected = OFFICIAL_KEYS | {k.replace("blocks.0.", "blocks.1.") for k in OFFICIAL_KEYS}
    assert keys == expected


def test_save_load_roundtrip_and_wrappers(tmp_path):
    m = _random_model()
    sd = m.state_dict()
    assert spec_from_state_dict(sd) == TINY
    path = tmp_path / "dinov3_tiny.pth"
    # Official training checkpoints wrap the backbone: {"teacher": {"backbone.xxx": ...}}
    torch.save({"teacher": {f"backbone.{k}": v for k, v in sd.items()} | {"dino_head.w": torch.zeros(1)}}, path)
    loaded = load_dinov3(path)
    x = torch.randn(2, 3, 48, 32)
    with torch.no_grad():
        c0, p0 = m.forward_features(x)
        c1, p1 = loaded.forward_features(x)
    assert p0.shape == (2, 3 * 2, 32) and c0.shape == (2, 32)
    torch.testing.assert_close(p0, p1)
    torch.testing.assert_close(c0, c1)


def test_rope_and_masked_k_bias_semantics():
    m = _random_model()
    d_head = 32 // 2
    expected = 100.0 ** (2 * torch.arange(d_head // 4, dtype=torch.float32) / (d_head // 2))
    torch.testing.assert_close(m.rope_embed.periods, expected)
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        _, p0 = m.forward_features(x)
        m.blocks[0].attn.qkv.bias[32:64] += 5.0     # K bias is masked out in DINOv3
        _, p1 = m.forward_features(x)
        m.blocks[0].attn.qkv.bias[0:32] += 5.0      # Q bias is not
        _, p2 = m.forward_features(x)
    torch.testing.assert_close(p0, p1)
    assert not torch.allclose(p1, p2)
    # RoPE makes patch tokens position-dependent: a spatially permuted image is not a permuted output
    with torch.no_grad():
        _, a = m.forward_features(x)
        _, b = m.forward_features(torch.roll(x, shifts=16, dims=3))
    assert not torch.allclose(a.reshape(2, 2, -1)[:, [1, 0]].reshape(4, -1), b[0], atol=1e-4)


def test_loader_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_dinov3(tmp_path / "missing.pth")
    sd = _random_model().state_dict()
    del sd["blocks.1.mlp.fc2.weight"]
    torch.save(sd, tmp_path / "broken.pth")
    with pytest.raises(ValueError, match="does not match"):
        load_dinov3(tmp_path / "broken.pth")
    torch.save({"foo": torch.zeros(1)}, tmp_path / "other.pth")
    with pytest.raises(ValueError, match="not a DINOv3"):
        load_dinov3(tmp_path / "other.pth")


def test_descriptor_masked_pooling(tmp_path):
    m = _random_model()
    desc = Dinov3Descriptor(m, input_size=32)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    box = np.array([40.0, 30.0, 40.0, 40.0])
    mask = np.zeros((60, 80), bool)
    mask[10:30, 20:40] = True            # top-left quarter of the box
    f = desc.describe(img, [Candidate(box), Candidate(box, mask=mask)])
    assert f.shape == (2, 32) and f.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0, rtol=1e-5)
    assert f[0] @ f[1] < 0.999           # the mask changes the pooling
    # with a mask covering exactly one patch cell, pooling = that patch token
    with torch.no_grad():
        crop = img[10:50, 20:60]
        import cv2
        x = cv2.resize(crop, (32, 32)).astype(np.float32) / 255.0
        x = (x - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
        _, tok = m.forward_features(torch.from_numpy(x.transpose(2, 0, 1)[None].astype(np.float32)))
    ref = torch.nn.functional.normalize(tok[0, 0], dim=0).numpy()
    np.testing.assert_allclose(f[1], ref, atol=1e-5)
    with pytest.raises(ValueError, match="zero-area mask"):
        desc.describe(img, [Candidate(box, mask=np.zeros((60, 80), bool))])
