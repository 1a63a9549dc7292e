"""`oavat-true-box`, `oavat-plan-on-prediction` and `oavat-plan-on-sighting` (bench/trackers.py): what
the planner is conditioned on."""
from __future__ import annotations

import numpy as np
import pytest

from algorithms.planning.planner import Path
from algorithms.planning.recovery import PlanSchedule, RecoveryController
from bench.policies import TrueBoxHook
from bench.trackers import TRACKERS, make_tracker


class _Recording:
    def __init__(self):
        self.boxes = []

    def plan(self, image, box_norm, seed=None):
        self.boxes.append(np.asarray(box_norm).copy())
        return Path(np.array([[0.5 * k, 0.0] for k in range(1, 9)]))


def test_the_true_box_replaces_the_plan_box_and_the_faced_point_stays():
    planner = _Recording()
    inner = RecoveryController(planner, dt=0.1, schedule=PlanSchedule(replan_every=2, max_plans=3),
                               direct_when_clear=False)
    hook = TrueBoxHook(inner)
    img = np.zeros((120, 160, 3), np.uint8)
    predicted, plan_box, truth = (np.array([0.8, 0.55, 0.15, 0.5]), np.array([0.6, 0.55, 0.15, 0.5]),
                                  np.array([0.2, 0.5, 0.1, 0.4]))
    hook.truth = truth
    a = hook(img, predicted, dt=0.1, plan_box=plan_box)
    assert planner.boxes[-1] == pytest.approx(truth)
    assert a[3] > 0, "still turning toward the prediction (right), not the true box"
    hook(img, predicted, dt=0.1, plan_box=plan_box)
    hook.truth = None                               # target behind the camera: the pipeline's plan box
    hook(img, predicted, dt=0.1, plan_box=plan_box)
    assert planner.boxes[-1] == pytest.approx(plan_box)
    hook.reset()
    assert not inner._active and inner.schedule.plans == 0


def test_the_diagnosis_is_a_named_tracker_with_a_planner():
    assert "oavat-true-box" in TRACKERS
    pol = make_tracker("oavat-true-box")
    assert pol.true_box and pol.planner_variant == "full"
    assert not make_tracker("oavat").true_box and not make_tracker("oavat-pid").true_box


def test_the_half_size_true_box_is_scaled_about_its_centre_as_the_plan_box_is():
    from types import SimpleNamespace

    pol = make_tracker("oavat-true-box-half")
    assert pol.true_box and pol.true_box_scale == 0.5 and make_tracker("oavat-true-box").true_box_scale == 1.0

    class _Pipe:
        planner = SimpleNamespace(truth=None)

        def step(self, rgb, stamp, aux=None, executed_action=None):
            return SimpleNamespace(action=np.zeros(4))

    pol.pipe = _Pipe()
    obs = SimpleNamespace(rgb=np.zeros((120, 160, 3), np.uint8), stamp=0.0, labels=None)
    pol.act(obs, {"amodal_box": np.array([80.0, 60.0, 32.0, 48.0]), "flown": np.zeros(4)})
    assert pol.pipe.planner.truth == pytest.approx([0.5, 0.5, 0.1, 0.2])


def test_planning_on_the_prediction_is_a_named_configuration():
    assert make_tracker("oavat-plan-on-prediction").overrides["plan_box_lead"] == 1.0
    assert make_tracker("oavat-plan-on-sighting").overrides["plan_box_lead"] == 0.0
    assert "plan_box_lead" not in make_tracker("oavat").overrides   # the pipeline's default (0.5)


def test_every_plan_tick_plans_by_default_and_direct_pursuit_is_a_named_configuration():
    for name, variant in (("oavat", "full"), ("oavat-nobox", "nobox")):
        pol = make_tracker(name)
        assert pol.planner_variant == variant
        hook = pol._planner_factory(0.1)
        assert hook.direct_when_clear is False and hook.planner.critic is not None   # the critic still selects
    for name, variant in (("oavat-direct", "full"), ("oavat-nobox-direct", "nobox"), ("oavat-fixed-pursuit", "full")):
        pol = make_tracker(name)
        assert pol.planner_variant == variant and pol._planner_factory(0.1).direct_when_clear is True
    assert make_tracker("oavat-fixed-pursuit")._planner_factory(0.1).scan_pursuit is False


def test_guidance_is_off_by_default_and_a_named_configuration():
    from algorithms.planning.planner import GuidanceConfig
    for name in ("oavat", "oavat-nobox"):
        assert make_tracker(name)._planner_factory(0.1).planner.guidance is None
    for name, variant in (("oavat-guided", "full"), ("oavat-nobox-guided", "nobox")):
        pol = make_tracker(name)
        assert pol.planner_variant == variant
        assert pol._planner_factory(0.1).planner.guidance == GuidanceConfig(step_m2=0.15, iterations=2)


@pytest.mark.parametrize("off, on, part", [("oavat-pid", "oavat-close-look", "close_look"),
                                           ("oavat-no-peek", "oavat-peek", "peek")])
def test_a_switchable_behaviour_has_named_configurations_with_and_without_it(off, on, part):
    from bench.track import run_episode
    seen = {}

    def on_step(policy, info, obs):
        seen[getattr(policy, part)] = getattr(policy.pipe.config, part).enabled

    for tracker in (off, on):
        run_episode(tracker, "parking_lot", 0, 1000, 2, on_step=on_step)
    assert seen == {False: False, True: True}
    assert make_tracker("oavat").peek and not make_tracker("oavat").close_look   # the defaults


def test_the_world_tuned_planners_are_named_configurations_with_their_own_checkpoints():
    for name, variant, file in (("oavat-world", "world", "planner-world.pt"),
                                ("oavat-world-nobox", "world-nobox", "planner-world-nobox.pt")):
        pol = make_tracker(name)
        assert pol.planner_variant == variant
        hook = pol._planner_factory(0.1)
        assert hook.planner.uses_box is (variant == "world") and hook.planner.critic is not None
        from bench.trackers import planner_checkpoint
        assert planner_checkpoint(variant).name == file



def test_the_sight_selection_is_on_by_default_and_off_in_a_named_configuration():
    assert make_tracker("oavat")._planner_factory(0.1).planner.sight_select is True
    hook = make_tracker("oavat-no-sight-select")._planner_factory(0.1)
    assert hook.planner.sight_select is False and hook.planner.critic is not None   # the critic still selects


def test_the_planner_before_the_noisy_box_fine_tune_is_a_named_configuration():
    from bench.trackers import planner_checkpoint
    pol = make_tracker("oavat-exact-box")
    assert pol.planner_variant == "exact-box" and planner_checkpoint("exact-box").name == "planner-exact-box.pt"
    assert pol._planner_factory(0.1).planner.uses_box
    assert make_tracker("oavat").planner_variant == "full" and planner_checkpoint("full").name == "planner.pt"
