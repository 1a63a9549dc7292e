"""The ORTrack adapter's real loading code, on an ORTrack-shaped checkout the test writes itself."""

import numpy as np
import pytest
import torch

from algo_synth import make_sequence
from ortrack_checkout import forgetting_checkouts, write_checkout
from test_alg_pipeline import DESC, SEG, on_distractor, on_target, proto_of, run

from algorithms.pipeline import OAVATPipeline
from algorithms.pipeline_config import PipelineConfig
from algorithms.tracking.stage import TrackingStage
from algorithms.tracking.ortrack import ORTrackConfig, ORTrackTracker, ORTrackUnavailable
from algorithms.tracking.state_machine import Phase, StateMachineConfig
from algorithms.types import iou


@pytest.fixture(autouse=True)
def fresh_lib_package():
    yield from forgetting_checkouts()


@pytest.fixture(scope="module")
def occluded_seq():
    return make_sequence(80, occlude=(50, 64))


def test_tracks_a_walker_and_its_score_falls_behind_a_wall(tmp_path, occluded_seq):
    seq = occluded_seq
    t = ORTrackTracker(ORTrackConfig(str(write_checkout(tmp_path)), model="tiny"))
    cuda_before = torch.Tensor.cuda
    t.init(seq.frames[0], seq.boxes[0])
    ious, confs = [], []
    for i in range(1, 64):
        box, c = t.update(seq.frames[i])
        ious.append(iou(box, seq.boxes[i]))
        confs.append(c)
    ious, confs = np.array(ious), np.array(confs)
    assert ious[:49].mean() > 0.7 and ious[:49].min() > 0.4
    assert confs[:49].min() > 0.5
    assert confs[50:].max() < 0.5 * confs[:49].mean()   # upstream returns none: read off its score map
    assert torch.Tensor.cuda is cuda_before            # the CPU shim is undone after every call
    assert t.last_similarity is None and t.initialized


def test_the_checkouts_own_confidence_is_used_and_the_appearance_term_gates_it(tmp_path, occluded_seq):
    seq = occluded_seq
    cfg = ORTrackConfig(str(write_checkout(tmp_path, return_confidence=True)), model="tiny")
    t = ORTrackTracker(cfg)
    returned = []
    track = t._ortrack.track
    t._ortrack.track = lambda image: returned.append(track(image)) or returned[-1]
    t.init(seq.frames[0], seq.boxes[0])
    _, c = t.update(seq.frames[1])
    assert c == returned[0]["confidence"] and 0.5 < c <= 1.0
    for sim, low in ((0.95, False), (0.2, True)):
        t.appearance = lambda frame, box, s=sim: s
        t.init(seq.frames[0], seq.boxes[0])
        _, c = t.update(seq.frames[1])
        assert (c == 0.0) if low else (c > 0.5)
        assert t.last_similarity == sim


def test_relocate_moves_the_search_without_a_new_template(tmp_path, occluded_seq):
    seq = occluded_seq
    t = ORTrackTracker(ORTrackConfig(str(write_checkout(tmp_path)), model="tiny"))
    t.init(seq.frames[0], seq.boxes[0])
    template = t._ortrack.template.clone()
    far = seq.boxes[10] + np.array([60.0, 0.0, 0.0, 0.0])  # a search region beside the walker
    t.relocate(far)
    np.testing.assert_allclose(t.box, far)
    t.relocate(seq.boxes[10])
    box, c = t.update(seq.frames[10])
    assert iou(box, seq.boxes[10]) > 0.5 and c > 0.5
    assert torch.equal(t._ortrack.template, template)
    with pytest.raises(RuntimeError, match="before init"):
        ORTrackTracker(t.config).relocate(far)


def test_the_pipeline_runs_on_ortrack_through_an_occlusion(tmp_path):
    seq = make_sequence(110, occlude=(50, 70), distractor=True)
    cfg = PipelineConfig(tracker=ORTrackConfig(str(write_checkout(tmp_path)), model="tiny"),
                         state=StateMachineConfig(plan_after=8))
    p = OAVATPipeline(cfg, proto_of(seq), SEG, DESC)
    assert isinstance(p.tracking.tracker, ORTrackTracker)
    res = run(p, seq)
    phases = [r.phase for r in res]
    vis = np.array(seq.visible) > 0.9
    assert on_target(res, seq)[vis].mean() > 0.9
    assert not on_distractor(res, seq).any()
    assert Phase.PREDICT in phases[50:70] and phases[-1] == Phase.TRACK


def test_tracking_stage_picks_the_tracker_from_its_config(tmp_path):
    from algorithms.tracking.sot import DCFTracker

    assert isinstance(TrackingStage().tracker, DCFTracker)
    stage = TrackingStage(ORTrackConfig(str(write_checkout(tmp_path)), model="tiny"))
    assert isinstance(stage.tracker, ORTrackTracker)


def test_what_is_missing_is_named(tmp_path):
    with pytest.raises(ValueError, match="project_dir is required"):
        ORTrackConfig()
    with pytest.raises(ValueError, match="device"):
        ORTrackConfig("x", device="tpu")
    with pytest.raises(ORTrackUnavailable, match="not an ORTrack checkout"):
        ORTrackTracker(ORTrackConfig(str(tmp_path / "nowhere")))
    root = write_checkout(tmp_path / "a", write_weights=False)
    with pytest.raises(ORTrackUnavailable, match="experiment file .*vit_base.yaml"):
        ORTrackTracker(ORTrackConfig(str(root), model="vit_base"))
    with pytest.raises(ORTrackUnavailable, match="checkpoint .*ORTrack_ep0300.pth.tar not found"):
        ORTrackTracker(ORTrackConfig(str(root), model="tiny"))
    bad = tmp_path / "bad.pth.tar"
    bad.write_text("not a checkpoint")
    with pytest.raises(ORTrackUnavailable, match="could not load .*bad.pth.tar"):
        ORTrackTracker(ORTrackConfig(str(root), model="tiny", checkpoint=str(bad)))
    if not torch.cuda.is_available():
        with pytest.raises(ORTrackUnavailable, match="no CUDA"):
            ORTrackTracker(ORTrackConfig(str(root), model="tiny", checkpoint=str(bad), device="cuda"))
    # a second checkout in the same process: its `lib` would be shadowed by the first one's
    other = write_checkout(tmp_path / "b")
    with pytest.raises(ORTrackUnavailable, match="different package named 'lib'"):
        ORTrackTracker(ORTrackConfig(str(other), model="tiny"))
