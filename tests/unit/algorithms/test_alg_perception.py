"""Segmenter, descriptor discrimination, prototype building, EMA gating."""

import numpy as np
import pytest

from algo_synth import make_sequence
from algorithms.perception.descriptor import HSVStripeDescriptor
from algorithms.perception.ema import EMAConfig, PrototypeUpdater
from algorithms.perception.prototype import (AmbiguousTargetError, NoTargetError, Prototype, build_prototype,
                                              flip_candidate)
from algorithms.perception.segmenter import LabelImageSegmenter, OptionalDependencyError, YoloESegmenter
from algorithms.types import Candidate, iou


@pytest.fixture(scope="module")
def seq():
    return make_sequence(30, distractor=True)


def test_label_segmenter(seq):
    seg = LabelImageSegmenter()
    cands = seg.segment(seq.frames[0], seq.labels[0])
    assert len(cands) == 2
    ious = sorted(max(iou(c.box, b) for c in cands) for b in (seq.boxes[0], seq.distractor_boxes[0]))
    assert ious[0] > 0.85
    assert all(c.mask is not None and c.mask.shape == (240, 320) for c in cands)
    with pytest.raises(ValueError, match="aux"):
        seg.segment(seq.frames[0], None)
    with pytest.raises(ValueError, match="shape"):
        seg.segment(seq.frames[0], np.zeros((10, 10), np.uint8))


def test_descriptor_discriminates_instances(seq):
    seg, desc = LabelImageSegmenter(), HSVStripeDescriptor()
    proto = build_prototype(seq.reference, seg, desc, aux=seq.reference_labels)
    assert proto.vector.shape == (desc.dim,) and proto.metadata["n_aug"] == 2
    correct = 0
    for f, lab, tb in zip(seq.frames, seq.labels, seq.boxes):
        cands = seg.segment(f, lab)
        feats = desc.describe(f, cands)
        np.testing.assert_allclose(np.linalg.norm(feats, axis=1), 1.0, rtol=1e-5)
        s = feats @ proto.vector
        best = cands[int(np.argmax(s))]
        correct += iou(best.box, tb) > 0.5
        assert s.max() > 0.5 and s.min() < 0.5   # target above eta_s, green-shirt distractor below
    assert correct == len(seq.frames)


def test_prototype_errors_and_roundtrip(seq, tmp_path):
    seg, desc = LabelImageSegmenter(), HSVStripeDescriptor()
    with pytest.raises(NoTargetError):
        build_prototype(seq.reference, seg, desc, aux=np.zeros((240, 320), np.uint8))
    with pytest.raises(AmbiguousTargetError) as ei:
        build_prototype(seq.frames[0], seg, desc, aux=seq.labels[0])   # two equal-size people
    assert len(ei.value.boxes) == 2
    p = build_prototype(seq.frames[0], seg, desc, aux=seq.labels[0], box=seq.boxes[0])
    path = tmp_path / "proto.npz"
    p.save(path)
    q = Prototype.load(path, expect_descriptor=desc.name)
    np.testing.assert_array_equal(p.vector, q.vector)
    assert q.metadata == p.metadata
    with pytest.raises(ValueError, match="expected"):
        Prototype.load(path, expect_descriptor="dinov3")
    # no pickle anywhere in the file
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_augment_switch_and_extra_views(seq):
    seg, desc = LabelImageSegmenter(), HSVStripeDescriptor()
    plain = build_prototype(seq.reference, seg, desc, aux=seq.reference_labels, augment=False)
    aug = build_prototype(seq.reference, seg, desc, aux=seq.reference_labels, augment=True)
    assert plain.metadata["n_aug"] == 0 and not np.allclose(plain.vector, aug.vector)
    calls = []

    def views(ref):
        calls.append(ref.shape)
        return [(seq.frames[0], np.where(seq.labels[0] == seq.labels[0][int(seq.boxes[0][1]), int(seq.boxes[0][0])],
                                         1, 0).astype(np.uint8))]

    ext = build_prototype(seq.reference, seg, desc, aux=seq.reference_labels, extra_views=views)
    assert calls and ext.metadata["n_generated_views"] == 1 and ext.metadata["n_aug"] == 2 + 3


def test_flip_candidate():
    img = np.zeros((10, 20, 3), np.uint8)
    m = np.zeros((10, 20), bool)
    m[1:3, 2:6] = True
    c = Candidate(np.array([4.0, 2.0, 4.0, 2.0]), mask=m)
    fi, fc = flip_candidate(img, c, "h")
    np.testing.assert_allclose(fc.box, [16.0, 2.0, 4.0, 2.0])
    assert fc.mask[1:3, 14:18].all() and fc.mask.sum() == 8
    _, fv = flip_candidate(img, c, "v")
    np.testing.assert_allclose(fv.box, [4.0, 8.0, 4.0, 2.0])


def test_ema_gate_refuses_distractor_and_occluder(seq):
    seg, desc = LabelImageSegmenter(), HSVStripeDescriptor()
    proto = build_prototype(seq.reference, seg, desc, aux=seq.reference_labels)
    cands = seg.segment(seq.frames[0], seq.labels[0])
    feats = desc.describe(seq.frames[0], cands)
    t = int(np.argmax([iou(c.box, seq.boxes[0]) for c in cands]))
    d = 1 - t
    gated = PrototypeUpdater(proto.vector, EMAConfig())
    sim_d = float(feats[d] @ gated.vector)
    # a tracker that jumped to the distractor offers the distractor's feature: refused
    dec = gated.propose(feats[d], distractor_similarity=float(feats[t] @ gated.vector))
    assert not dec.applied and dec.reason in ("low_similarity", "low_margin")
    np.testing.assert_allclose(gated.vector, proto.vector)
    # the ungated paper rule would have blended it in
    ungated = PrototypeUpdater(proto.vector, EMAConfig(gated=False))
    assert ungated.propose(feats[d]).applied and float(ungated.vector @ feats[d]) > sim_d
    # the true target with a clear margin is accepted; heavily overlapped it is refused
    assert gated.propose(feats[t], distractor_similarity=sim_d).applied
    dec = gated.propose(feats[t], distractor_similarity=sim_d, overlap=0.6)
    assert not dec.applied and dec.reason == "occluded"


def test_yoloe_missing_file_and_dependency(tmp_path):
    with pytest.raises(FileNotFoundError):
        YoloESegmenter(tmp_path / "nope.pt")
    w = tmp_path / "yoloe-11s-seg.pt"
    w.write_bytes(b"x")
    try:
        import ultralytics  # noqa: F401
        pytest.skip("ultralytics installed; dependency-error path not testable")
    except ImportError:
        pass
    with pytest.raises(OptionalDependencyError, match="pip install"):
        YoloESegmenter(w)


def test_a_letterboxed_mask_is_put_back_on_the_frame():
    from algorithms.perception.segmenter import unletterbox_mask
    from algorithms.types import box_from_mask
    # a 120 x 160 frame at imgsz 320: scaled x2 to 240 x 320, padded 8 rows top and bottom to 256
    frame = np.zeros((120, 160), bool)
    frame[40:100, 50:70] = True
    boxed = np.zeros((256, 320), np.float32)
    boxed[8 + 80:8 + 200, 100:140] = 1.0
    back = unletterbox_mask(boxed, (120, 160))
    assert back.shape == (120, 160) and back.dtype == bool
    assert np.allclose(box_from_mask(back), box_from_mask(frame), atol=1.0)
    assert unletterbox_mask(frame, (120, 160)) is not frame and np.array_equal(unletterbox_mask(frame, (120, 160)), frame)
    with pytest.raises(ValueError):
        unletterbox_mask(np.zeros((0, 3)), (120, 160))


def test_yoloe_asks_ultralytics_for_masks_at_the_frame_s_size(tmp_path, monkeypatch):
    # ultralytics is an optional extra (not installed here): a stand-in module with its YOLOE
    # interface records the call, so the adaptor's side of it is checked
    import sys
    import types

    calls = {}

    class _T:   # the tensors' .cpu().numpy()
        def __init__(self, a):
            self.a = np.asarray(a)

        def cpu(self):
            return self

        def numpy(self):
            return self.a

    class _YOLOE:
        def __init__(self, path):
            calls["path"] = path

        def get_text_pe(self, classes):
            return classes

        def set_classes(self, classes, pe):
            calls["classes"] = classes

        def predict(self, image, **kw):
            calls["kw"] = kw
            h, w = image.shape[:2]
            mask = np.zeros((1, h, w), np.float32)
            mask[0, 40:100, 50:70] = 1.0
            return [types.SimpleNamespace(boxes=_Boxes(), masks=types.SimpleNamespace(data=_T(mask)))]

    class _Boxes:
        xyxy, conf = _T([[50.0, 40.0, 70.0, 100.0]]), _T([0.9])

        def __len__(self):
            return 1

    monkeypatch.setitem(sys.modules, "ultralytics", types.SimpleNamespace(YOLOE=_YOLOE))
    w = tmp_path / "yoloe-11s-seg.pt"
    w.write_bytes(b"x")
    seg = YoloESegmenter(w)
    cands = seg.segment(np.zeros((120, 160, 3), np.uint8))
    assert calls["kw"]["retina_masks"] is True and calls["classes"] == ["person"]
    assert len(cands) == 1 and cands[0].mask.shape == (120, 160)
    assert np.allclose(cands[0].box, [60.0, 70.0, 20.0, 60.0])
