"""The hand-over diagnoses (bench/diagnoses.py `PipelineGuidedWhen`): the pipeline runs every step,
and on the steps its trigger picks a guide's command is returned instead of the pipeline's."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.diagnoses import PipelineGuidedWhen
from bench.trackers import TRACKERS, make_tracker
from sim import OraclePolicy, TrackingWorld, WorldConfig


@pytest.fixture(scope="module")
def world():
    with TrackingWorld(WorldConfig(map_name="parking_lot", seed=1000, max_steps=20)) as w:
        yield w


def _start(world, name):
    obs, info = world.reset(1000)
    policy = make_tracker(name)
    policy.reset(world, obs, info)
    return policy, obs, info


def test_the_truth_flies_only_while_the_target_is_truly_partly_hidden(world):
    policy, obs, info = _start(world, "oavat-oracle-hidden")
    a = policy.act(obs, dict(info, visible_fraction=1.0))
    assert np.array_equal(a, policy.last.action), "in full view the pipeline's own command"
    obs, *_, info = world.step(a)
    hidden = dict(info, visible_fraction=0.3)
    a = policy.act(obs, hidden)
    law = OraclePolicy().act(obs, hidden)
    assert a[[0, 2, 3]] == pytest.approx(law[[0, 2, 3]]), "hidden: the ground-truth P law"
    assert not np.allclose(a, policy.last.action)


def _is_the_oracles(a, obs, info):
    return a[[0, 2, 3]] == pytest.approx(OraclePolicy().act(obs, info)[[0, 2, 3]])


@pytest.mark.parametrize("name, early", [("oavat-oracle-long", False), ("oavat-oracle-onset", True)])
def test_long_and_onset_split_the_hidden_steps_at_a_second_out_of_sight(world, name, early):
    """The long trigger takes over after LONG_HIDDEN_STEPS out of sight, the onset one up to then."""
    policy, obs, info = _start(world, name)
    for k in range(1, PipelineGuidedWhen.LONG_HIDDEN_STEPS + 1):
        gone = dict(info, visible_fraction=0.1)
        a = policy.act(obs, gone)
        oracle_now = early if k < PipelineGuidedWhen.LONG_HIDDEN_STEPS else not early
        if oracle_now:
            assert _is_the_oracles(a, obs, gone), f"step {k}"
        else:
            assert np.array_equal(a, policy.last.action), f"step {k}"
        obs, *_, info = world.step(a)
    half = dict(info, visible_fraction=0.5)   # back in sight, still partly hidden: the count starts again
    a = policy.act(obs, half)
    assert _is_the_oracles(a, obs, half) if early else np.array_equal(a, policy.last.action)


@pytest.mark.parametrize("name, takes", [("oavat-oracle-partly", {1.0: False, 0.5: True, 0.2: True, 0.1: False}),
                                         ("oavat-oracle-out", {1.0: False, 0.5: False, 0.2: False, 0.1: True})])
def test_partly_and_out_split_the_hidden_steps_at_the_metrics_threshold(world, name, takes):
    """partly: hidden (under 0.8) yet in sight by the SR metric (0.2 or more); out: under 0.2."""
    policy, obs, info = _start(world, name)
    for vf, oracle in takes.items():
        seen = dict(info, visible_fraction=vf)
        a = policy.act(obs, seen)
        if oracle:
            assert _is_the_oracles(a, obs, seen), f"visible fraction {vf}"
        else:
            assert np.array_equal(a, policy.last.action), f"visible fraction {vf}"
        obs, *_, info = world.step(a)


def test_the_lost_trigger_follows_the_pipeline_phase(world):
    """In TRACK the pipeline's own command; once frames without anyone in them have taken the
    pipeline out of TRACK, the oracle's (on the true pose, whatever the pipeline sees)."""
    from dataclasses import replace

    from algorithms.tracking.state_machine import Phase
    policy, obs, info = _start(world, "oavat-oracle-lost")
    seen = []
    for k in range(20):
        blank = k >= 3   # the camera sees an empty scene: no candidate, the tracker's confidence falls
        view = replace(obs, rgb=np.zeros_like(obs.rgb), labels=np.zeros_like(obs.labels), instances=[]) if blank else obs
        a = policy.act(view, info)
        phase = policy.pipe.state.phase
        seen.append(phase)
        if phase is Phase.TRACK:
            assert np.array_equal(a, policy.last.action), f"step {k}"
        else:
            assert a[[0, 3]] == pytest.approx(OraclePolicy().act(obs, info)[[0, 3]]), f"step {k}"
            assert not np.allclose(a, policy.last.action), f"step {k}: the pipeline's own command"
        obs, *_, info = world.step(a)
    assert seen[0] is Phase.TRACK and any(p is not Phase.TRACK for p in seen), seen


def test_the_filter_guide_steers_the_same_law_on_the_pipelines_own_estimate(world):
    policy, obs, info = _start(world, "oavat-filter-hidden")
    for _ in range(3):   # the world-frame filter starts on the first confident frames
        a = policy.act(obs, dict(info, visible_fraction=1.0))
        obs, *_, info = world.step(a)
    a = policy.act(obs, dict(info, visible_fraction=0.0))
    ground, odom = policy.pipe.ground, policy.pipe.odometry
    assert ground is not None and ground.initialized
    fwd, left = odom.to_body(ground.position)
    law = OraclePolicy()
    assert a[0] == pytest.approx(law.k_rho * (math.hypot(fwd, left) - law.d_star))
    assert a[3] == pytest.approx(law.k_theta * math.atan2(-left, fwd))
    assert a[2] == pytest.approx(policy.last.action[2]), "altitude stays the pipeline's"


@pytest.mark.parametrize("name, guide", [("oavat-truth-filter-side", "truth-filter-side"),
                                         ("oavat-filter-true-side", "filter-true-side"),
                                         ("oavat-true-bearing", "true-bearing"), ("oavat-true-range", "true-range")])
def test_the_law_takes_each_input_from_its_named_source(world, name, guide):
    from algorithms.control.peek import PeekConfig, cross_speed, hidden_side_from_motion
    law = OraclePolicy()
    range_from, bearing_from, side_from = PipelineGuidedWhen.LAW_INPUTS[guide]
    policy, obs, info = _start(world, name)
    for _ in range(3):
        a = policy.act(obs, dict(info, visible_fraction=1.0))
        prev_target = np.asarray(info["target_pose"][:2])
        obs, *_, info = world.step(a)
    a = policy.act(obs, dict(info, visible_fraction=0.0))
    ground, odom = policy.pipe.ground, policy.pipe.odometry
    fwd, left = odom.to_body(ground.position)
    rho = info["rho"] if range_from == "truth" else math.hypot(fwd, left)
    theta = info["theta"] if bearing_from == "truth" else math.atan2(-left, fwd)
    assert a[0] == pytest.approx(law.k_rho * (rho - law.d_star))
    assert a[3] == pytest.approx(law.k_theta * theta)
    if side_from == "truth":   # the truth's last step across the line of sight
        target = np.asarray(info["target_pose"][:2])
        cross = cross_speed(target, (target - prev_target) / world.config.dt, np.asarray(info["drone_pose"][:2]))
    else:
        cross = cross_speed(ground.position, ground.velocity, np.array([odom.x, odom.y]))
    side = hidden_side_from_motion(True, cross, PeekConfig())
    assert np.sign(a[1]) == -side


def test_the_map_slide_turns_the_coasting_along_the_true_walls(world):
    policy, obs, info = _start(world, "oavat-map-slide")
    for _ in range(3):
        a = policy.act(obs, info)
        obs, *_, info = world.step(a)
    ground = policy.pipe.ground
    assert ground is not None and ground.initialized and ground is policy._wrapped
    # head the filter at 2 m/s for the nearest wall of the room, in the world frame
    r, d = policy._rotation()
    p_world = r @ ground.position + d
    grid = world.occupancy_grid()
    heading = np.array([1.0, 0.0])
    x = p_world.copy()
    while policy._is_free(*x):
        x = x + 0.1 * heading
    ground._kf.x[:2, 0] = r.T @ (x - 0.15 * heading - d)
    ground._kf.x[2:, 0] = r.T @ (2.0 * heading)
    before = policy.slides
    ground.predict(0.1, coasting=True)
    assert policy.slides == before + 1
    after = r @ ground.position + d
    assert policy._is_free(*after), "the coasting stayed out of the wall"
    assert np.hypot(*ground.velocity) == pytest.approx(2.0 * math.exp(-0.1 / ground.config.velocity_tau_s))
    assert grid.is_free(*after)
    ground.predict(0.1, coasting=False)   # in TRACK the filter is the plain one
    assert policy.slides == before + 1


def test_the_cue_trigger_judges_without_sliding(world):
    policy, obs, info = _start(world, "oavat-filter-cue")
    assert policy.pipe.config.peek.enabled and policy.pipe.peek.config.speed_mps == 0.0
    for _ in range(3):
        a = policy.act(obs, info)
        assert np.all(np.isfinite(a))
        obs, *_, info = world.step(a)


def test_bad_triggers_and_guides_are_named():
    assert {"oavat-oracle-hidden", "oavat-oracle-long", "oavat-oracle-onset", "oavat-filter-onset", "oavat-oracle-lost", "oavat-filter-hidden", "oavat-filter-cue",
            "oavat-filter-true-side", "oavat-truth-filter-side", "oavat-true-bearing", "oavat-true-range",
            "oavat-map-slide", "oavat-oracle-partly", "oavat-oracle-out"} <= set(TRACKERS)
    with pytest.raises(ValueError, match="when"):
        PipelineGuidedWhen("sometimes")
    with pytest.raises(ValueError, match="guide"):
        PipelineGuidedWhen("hidden", "map")


def test_the_cue_is_the_onset_only_and_keeps_its_judgement_on_frames_without_detection(world):
    from types import SimpleNamespace

    from algorithms.tracking.state_machine import Phase
    policy, _, _ = _start(world, "oavat-filter-cue")
    pipe = policy.pipe   # a real pipeline; this step's state is set by hand below
    pipe._peek_expected = np.array([100.0, 100.0, 40.0, 100.0])

    def judge(phase, box=None, detected=True):
        pipe.state = SimpleNamespace(phase=phase)
        pipe._peek_box, pipe._frame_det = box, (object() if detected else None)
        return policy._pipeline_hidden()

    assert judge(Phase.TRACK, pipe._peek_expected.copy()) is False
    assert judge(Phase.TRACK, np.array([100.0, 100.0, 20.0, 100.0])) is True, "half its width: partly hidden"
    assert judge(Phase.TRACK, None, detected=False) is True, "no detection ran: the last judgement stands"
    assert judge(Phase.TRACK, np.array([100.0, 100.0, 40.0, 90.0])) is False
    assert judge(Phase.TRACK, None, detected=False) is False
    assert judge(Phase.TRACK, None) is True, "detections, none of them the target"
    assert judge(Phase.PREDICT) is True
    assert judge(Phase.PLAN) is False, "out of sight for long: the planner's"
    assert judge(Phase.DETECT) is False
