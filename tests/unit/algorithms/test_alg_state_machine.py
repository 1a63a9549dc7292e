"""Life-cycle transitions on scripted sequences."""

import pytest

from algorithms.tracking.state_machine import Phase, StateMachineConfig, TrackStateMachine


def run(script, **cfg):
    sm = TrackStateMachine(StateMachineConfig(**cfg))
    phases, events = [], []
    for obs in script:
        m, c = obs
        ev = sm.step(matched=m, confident=c)
        phases.append(sm.phase)
        events += ev
    return phases, events


def test_detect_track_predict_plan_reacquire():
    script = [(False, False)] * 2 + [(True, False)] + [(False, True)] * 3 + [(False, False)] * 5 + [(True, False)]
    phases, events = run(script, plan_after=3, give_up_after=50)
    assert [p.value for p in phases] == (["detect"] * 2 + ["track"] * 4 + ["predict"] * 2 + ["plan"] * 3
                                         + ["track"])
    assert [(e.frame, e.src.value, e.dst.value, e.reason) for e in events] == [
        (2, "detect", "track", "detected"),
        (6, "track", "predict", "low_confidence"),
        (8, "predict", "plan", "lost_too_long"),
        (11, "plan", "track", "reacquired"),
    ]


def test_short_dropout_recovers_without_plan():
    phases, events = run([(True, False), (False, False), (False, True), (False, True)], plan_after=3)
    assert phases == [Phase.TRACK, Phase.PREDICT, Phase.TRACK, Phase.TRACK]
    assert events[-1].reason == "confidence_recovered"


def test_give_up_returns_to_detect():
    phases, events = run([(True, False)] + [(False, False)] * 5, plan_after=2, give_up_after=5)
    assert phases[-1] == Phase.DETECT and phases[-2] == Phase.PLAN
    assert events[-1].reason == "gave_up"


def test_enum_values_and_config():
    assert [p.value for p in Phase] == ["detect", "track", "predict", "plan"]
    with pytest.raises(ValueError, match="give_up_after"):
        StateMachineConfig(plan_after=5, give_up_after=5)
    with pytest.raises(ValueError, match="plan_after must be >= 2"):
        StateMachineConfig(plan_after=1)    # PREDICT holds the first lost frame: PLAN could not come on it


def test_plan_comes_on_the_plan_after_th_lost_frame():
    phases, _ = run([(True, False)] + [(False, False)] * 4, plan_after=2)
    assert phases == [Phase.TRACK, Phase.PREDICT, Phase.PLAN, Phase.PLAN, Phase.PLAN]
