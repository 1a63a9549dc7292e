import pytest
import zenoh

from protocol.keys import Keys, validate_vehicle


def test_every_key_is_a_valid_zenoh_key_expression():
    keys = Keys("tello-1")
    for k in keys.all_static():
        assert str(zenoh.KeyExpr(k)) == k
        assert k == k.lower() and k.startswith("oavat/tello-1/")


def test_layout():
    k = Keys("v")
    assert k.frame == "oavat/v/video/frame"
    assert k.track_state == "oavat/v/track/state"
    assert k.plan_path == "oavat/v/plan/path"
    assert k.cmd_velocity == "oavat/v/cmd/velocity"
    assert k.alive("planner") == "oavat/v/alive/planner"
    assert zenoh.KeyExpr(k.alive_all).intersects(zenoh.KeyExpr(k.alive("tracking")))


@pytest.mark.parametrize("bad", ["", "Tello", "a/b", "a b", "*", "x" * 80])
def test_bad_vehicle_names_are_refused(bad):
    with pytest.raises(ValueError, match="vehicle"):
        Keys(bad)
    with pytest.raises(ValueError):
        validate_vehicle(bad)


def test_unknown_operator_op_is_refused():
    with pytest.raises(ValueError, match="operator op"):
        Keys("v").operator("selfdestruct")
