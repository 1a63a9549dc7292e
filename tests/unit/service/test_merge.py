import numpy as np
import pytest

from algorithms.control.follow import FollowController
from protocol import PlannedPath, TrackState
from service.config import MergeConfig
from service.merge import CommandMerger, extrapolate_box


class StraightFollower:
    """Minimal path tracker for the merge's logic tests: fixed forward speed for `steps` calls."""

    def __init__(self, steps=3):
        self.steps, self.left, self.resets, self.done = steps, 0, 0, False

    def reset(self, waypoints, look_at=None):
        self.left, self.resets, self.done = self.steps, self.resets + 1, False

    def step(self, dt, pose_delta=None, look_at=None):
        if self.left == 0:
            self.done = True
            return np.zeros(4)
        self.left -= 1
        return np.array([0.5, 0.0, 0.0, 0.0])


def _state(seq, phase="track", box=(120.0, 60.0, 20.0, 48.0), kalman=None):
    return TrackState(phase=phase, frame_width=160, frame_height=120, box=box, confidence=0.9,
                      kalman=kalman, frame_seq=seq)


def _merger(**kw):
    return CommandMerger(MergeConfig(**kw), FollowController(), StraightFollower())


def test_no_video_means_land_then_stale_video_means_hover():
    m = _merger()
    assert m.command(0.0).source == "land"
    m.on_frame(1, 10.0)
    m.on_track(_state(1))
    assert m.command(10.01).source == "track"
    assert m.command(10.0 + 0.31).source == "hover"
    c = m.command(10.0 + 3.1)
    assert c.source == "land" and np.all(c.action == 0)


def test_stale_track_state_means_hover_even_with_fresh_video():
    m = _merger(track_timeout_s=0.35)
    m.on_frame(1, 0.0)
    m.on_track(_state(1))
    for seq in range(2, 20):
        m.on_frame(seq, seq * 0.03)
    c = m.command(19 * 0.03)
    assert c.source == "hover" and "stale" in c.reason and np.all(c.action == 0)


def test_tracking_turns_toward_target_and_is_slew_limited():
    m = _merger()
    t = 0.0
    yaw = []
    for seq in range(1, 30):
        t += 1 / 35
        m.on_frame(seq, t)
        m.on_track(_state(seq))
        c = m.command(t + 0.002)
        yaw.append(c.action[3])
    assert all(y > 0 for y in yaw[1:]), "target right of centre: turn right (+yaw)"
    steps = np.diff([0.0] + yaw)
    assert np.all(steps <= MergeConfig().slew_yaw / 35 + 1e-6)


def test_extrapolation_uses_kalman_velocity():
    st = _state(1, kalman=(100, 60, 20, 40, 50, 0, 0, 0))
    assert extrapolate_box(st, 0.1)[0] == pytest.approx(105.0)
    assert extrapolate_box(_state(1, box=(1, 2, 3, 4)), 0.5)[0] == 1
    bad = _state(1, kalman=(100, 60, -20, 40, 0, 0, 0, 0))
    assert extrapolate_box(bad, 0.1) is None


def test_plan_phase_follows_fresh_plan_then_hovers_when_done():
    m = _merger()
    m.on_frame(1, 0.0)
    m.on_track(_state(1, phase="plan", box=None, kalman=None))
    assert m.command(0.01).reason == "waiting for plan"
    m.on_plan(PlannedPath(plan_id=7, waypoints=[(1.0, 0.0), (2.0, 0.5)], frame_seq=1))
    sources = [m.command(0.02 + 0.01 * i).source for i in range(5)]
    assert sources[:3] == ["plan"] * 3 and sources[3:] == ["hover", "hover"]
    assert m.follower.resets == 1


def test_a_finished_plan_with_a_look_at_point_keeps_turning_to_the_target():
    from algorithms.planning.follower import PathFollower
    m = CommandMerger(MergeConfig(), FollowController(), PathFollower())
    m.on_frame(1, 0.0)
    m.on_track(_state(1, phase="plan", box=None, kalman=None))
    m.on_plan(PlannedPath(plan_id=2, waypoints=[(0.05, 0.0)], look_at=(0.5, 3.0), frame_seq=1))  # already there
    m.command(0.05)
    c = m.command(0.1)   # (the first command of a merger has dt 0: the slew limit holds it at 0)
    assert c.source == "plan" and "facing the target" in c.reason
    assert c.action[0] == 0 and c.action[1] == 0 and c.action[3] < 0    # target on the left: turn left
    m.on_plan(PlannedPath(plan_id=3, waypoints=[(0.05, 0.0)], frame_seq=1))                      # no look-at
    assert m.command(0.15).source == "hover"


def test_the_look_at_point_follows_the_coasting_box_of_each_track_state():
    from algorithms.planning.follower import PathFollower
    m = CommandMerger(MergeConfig(), FollowController(), PathFollower())
    m.on_frame(1, 0.0)
    m.on_track(_state(1, phase="plan", box=(20.0, 60.0, 20.0, 60.0)))            # predicted left
    m.on_plan(PlannedPath(plan_id=2, waypoints=[(0.05, 0.0)], look_at=(0.5, 3.0), frame_seq=1))
    m.command(0.05)
    assert m.command(0.1).action[3] < 0                                           # turn left
    m.on_frame(2, 0.1)
    m.on_track(_state(2, phase="plan", box=(150.0, 60.0, 20.0, 60.0)))           # it walked on, right
    m.command(0.15)
    assert m.command(0.25).action[3] > 0                                          # turn right


def test_a_direct_plan_pursues_the_coasting_box():
    m = _merger()
    m.on_frame(1, 0.0)
    m.on_track(_state(1, phase="plan", box=(150.0, 60.0, 20.0, 40.0)))   # predicted right, far
    m.on_plan(PlannedPath(plan_id=4, status="direct", reason="line clear", frame_seq=1))
    m.command(0.05)
    c = m.command(0.1)
    assert c.source == "track" and "direct pursuit" in c.reason
    assert c.action[3] > 0 and c.action[0] > 0                            # turn right, close in
    m.on_frame(40, 3.0)
    m.on_track(_state(40, phase="plan", box=(150.0, 60.0, 20.0, 40.0)))
    c = m.command(3.05)
    assert c.source == "hover" and c.reason == "plan stale"               # the direct plan went stale


def test_gave_up_plan_hovers_with_reason():
    m = _merger()
    m.on_frame(1, 0.0)
    m.on_track(_state(1, phase="plan", box=None))
    m.on_plan(PlannedPath(plan_id=3, status="gave_up", reason="gave up after 5 plans", frame_seq=1))
    c = m.command(0.01)
    assert c.source == "hover" and "gave up" in c.reason


def test_out_of_order_results_are_ignored():
    m = _merger()
    m.on_frame(1, 0.0)
    m.on_frame(2, 0.03)
    m.on_track(_state(2))
    m.on_track(_state(1, phase="detect"))
    assert m.track.frame_seq == 2


def test_non_finite_controller_output_is_refused():
    class Broken:
        def reset(self):
            pass

        def act(self, box, size, dt):
            return np.array([np.nan, 0, 0, 0])

    m = CommandMerger(MergeConfig(), Broken())
    m.on_frame(1, 0.0)
    m.on_track(_state(1))
    c = m.command(0.01)
    assert c.source == "hover" and np.all(c.action == 0)


def test_the_merge_sweeps_the_look_at_point_like_the_lock_step_hook():
    from algorithms.planning.follower import PathFollower
    from algorithms.planning.recovery import LookScan
    yaw = {}
    for amp in (35.0, 0.0):
        m = CommandMerger(MergeConfig(), FollowController(), PathFollower(), scan=LookScan(amp))
        m.on_frame(1, 1 / 35)
        m.on_plan(PlannedPath(plan_id=2, waypoints=[(0.05, 0.0)], look_at=(3.0, 0.0), frame_seq=1))  # ahead
        yaw[amp] = []
        for k in range(1, 71):                                          # 2 s of 35 FPS frames, all in PLAN
            m.on_frame(k, k / 35)
            m.on_track(_state(k, phase="plan", box=(80.0, 66.0, 20.0, 60.0)))  # predicted straight ahead
            yaw[amp].append(m.command(k / 35 + 0.001).action[3])
    assert max(abs(y) for y in yaw[0.0]) < 1e-9                        # facing it already: no turn
    assert max(abs(y) for y in yaw[35.0][:34]) < 1e-9                   # the sweep waits 1 s ...
    assert min(yaw[35.0]) < -0.1                                        # ... then turns left first


def test_the_path_follower_dead_reckons_on_the_motion_the_vehicle_reports():
    """Held by a wall (the vehicle reports no motion) the merge keeps flying the path's start;
    with no report it assumes its (limited, slewed) commands were flown."""
    from algorithms.planning.follower import PathFollower

    poses = {}
    for report in ("none", "held", "sent"):
        m = CommandMerger(MergeConfig(), FollowController(), PathFollower())
        m.on_frame(1, 0.0)
        m.on_track(_state(1, phase="plan", box=None))
        m.on_plan(PlannedPath(plan_id=5, waypoints=[(0.5 * k, 0.0) for k in range(1, 9)], frame_seq=1))
        for i in range(1, 11):
            c = m.command(0.03 * i)
            assert c.source == "plan"
            if report == "held":
                m.on_motion(np.zeros(4))
            elif report == "sent":
                m.on_motion(c.action)
        poses[report] = m.follower.pose
    assert np.allclose(poses["held"], 0.0)
    assert poses["sent"][0] > 0.02 and abs(poses["sent"][1]) < 1e-9
    # the follower's own commands are not what the slew limit let through: it thinks it flew further
    assert poses["none"][0] > poses["sent"][0]
    before = m.follower.pose
    m.on_motion(np.array([np.nan, 0, 0, 0]))   # a broken report is forgotten: its own command again
    m.on_frame(2, 0.3)
    m.on_track(_state(2, phase="plan", box=None))
    assert m.command(0.33).source == "plan"
    assert m.follower.pose[0] > before[0]


def test_the_look_scan_sweeps_a_direct_pursuit_once_the_plan_phase_is_a_second_old():
    from algorithms.planning.recovery import LookScan

    yaw = {}
    for on in (False, True):
        m = CommandMerger(MergeConfig(), FollowController(), StraightFollower(), scan=LookScan(), scan_pursuit=on)
        m.on_frame(1, 1 / 30.0)   # a result is always about a frame already sent
        m.on_plan(PlannedPath(plan_id=1, status="direct", reason="line clear", frame_seq=1))
        yaw[on] = []
        for i in range(1, 60):   # 30 Hz for ~2 s, the prediction straight ahead
            t = i / 30.0
            m.on_frame(i, t)
            m.on_track(_state(i, phase="plan", box=(80.0, 60.0, 20.0, 40.0)))
            c = m.command(t + 0.005)
            assert c.source == "track" and "direct pursuit" in c.reason
            yaw[on].append(c.action[3])
    assert np.allclose(yaw[False], 0.0, atol=1e-6) and np.allclose(yaw[True][:25], 0.0, atol=1e-6)   # the 1 s delay
    assert min(yaw[True][40:]) < -0.2   # 1.6 s: the scan at +35 deg (left): turning left (yaw_rate + = clockwise)


def test_a_result_about_a_frame_not_yet_sent_is_refused():
    # a leftover of an earlier run (or a bogus one) would otherwise shadow every real result
    m = _merger()
    m.on_frame(10, 0.0)
    m.on_track(_state(10 ** 9))
    assert m.track is None
    m.on_plan(PlannedPath(plan_id=1, status="active", frame_seq=10 ** 9))
    assert m.plan is None
    m.on_track(_state(10))
    m.on_frame(11, 0.03)
    assert m.command(0.04).source == "track"


def test_a_fresh_result_replaces_one_whose_frame_is_forgotten():
    m = CommandMerger(MergeConfig(), FollowController())
    m.frames.capacity = 4
    m.on_frame(50, 0.0)
    m.on_track(_state(50))
    for seq in range(1, 5):  # the frame clock forgets frame 50 (e.g. numbering restarted)
        m.on_frame(seq, 0.01 * seq)
    m.on_track(_state(4))
    assert m.track.frame_seq == 4


def test_a_track_state_with_no_frame_size_is_ignored():
    m = _merger()
    m.on_frame(1, 0.0)
    m.on_track(TrackState(phase="track", frame_width=0, frame_height=0, box=(1.0, 1.0, 2.0, 2.0), frame_seq=1))
    assert m.track is None


def test_a_result_that_breaks_the_merge_is_dropped_and_the_no_video_rule_still_holds():
    class Raising:
        def reset(self):
            pass

        def act(self, box, size, dt):
            raise ValueError("bad box")

    m = CommandMerger(MergeConfig(), Raising())
    m.on_frame(1, 0.0)
    m.on_track(_state(1))
    c = m.command(0.01)
    assert c.source == "hover" and "merge failed" in c.reason and m.track is None
    assert m.command(3.5).source == "land"


def test_the_tracking_worker_s_slide_is_added_in_track_and_predict_only():
    import msgspec
    m = _merger()
    t, out, seq = 0.0, {}, 0
    for phase in ("track", "predict"):
        for _ in range(30):
            seq, t = seq + 1, t + 1 / 35
            m.on_frame(seq, t)
            m.on_track(msgspec.structs.replace(_state(seq, phase=phase, box=(80.0, 60.0, 20.0, 48.0)), lateral=-0.8))
            out[phase] = m.command(t + 0.002)
    assert out["track"].action[1] == pytest.approx(-0.8) and out["predict"].action[1] == pytest.approx(-0.8)
    plain = _merger()   # the same state without a slide: the box controller's lateral 0
    plain.on_frame(1, 0.0)
    plain.on_track(_state(1, box=(80.0, 60.0, 20.0, 48.0)))
    assert plain.command(0.01).action[1] == 0.0
    m.on_frame(seq + 1, t + 0.03)
    m.on_track(msgspec.structs.replace(_state(seq + 1, phase="track"), lateral=float("nan")))
    c = m.command(t + 0.032)
    assert c.source == "hover" and np.all(c.action == 0)   # a non-finite slide is refused: hover


def test_a_restarted_planner_s_first_path_is_followed_although_its_id_repeats():
    m = _merger()
    fol = m.follower
    m.on_frame(1, 0.0)
    m.on_track(_state(1, phase="plan"))
    m.on_plan(PlannedPath(plan_id=0, waypoints=[(1.0, 0.0), (2.0, 0.0)], frame_seq=1))
    assert m.command(0.01).source == "plan" and fol.resets == 1
    m.on_frame(2, 0.05)
    m.on_track(_state(2, phase="plan"))
    # the planner died and came back: its ids start from 0 again, on a newer frame
    m.on_plan(PlannedPath(plan_id=0, waypoints=[(0.0, 1.0), (0.0, 2.0)], frame_seq=2))
    assert m.command(0.06).source == "plan" and fol.resets == 2   # the new path, not the old one's rest


def test_the_box_pids_start_afresh_after_a_path_was_flown():
    m = _merger()
    t, seq = 0.0, 0
    for _ in range(20):   # tracking a target off to the right: the yaw PID winds up
        seq, t = seq + 1, t + 1 / 35
        m.on_frame(seq, t)
        m.on_track(_state(seq, box=(150.0, 60.0, 20.0, 48.0)))
        m.command(t + 0.001)
    seq, t = seq + 1, t + 1 / 35
    m.on_frame(seq, t)
    m.on_track(_state(seq, phase="plan"))
    m.on_plan(PlannedPath(plan_id=1, waypoints=[(1.0, 0.0), (2.0, 0.0)], frame_seq=seq))
    assert m.command(t + 0.001).source == "plan"
    seq, t = seq + 1, t + 1 / 35
    m.on_frame(seq, t)
    box = (100.0, 60.0, 20.0, 48.0)
    m.on_track(_state(seq, box=box))        # re-acquired
    fresh = FollowController()
    expected = fresh.act(np.array(box), (160, 120), 1 / 35)
    got = m.controller.act(np.array(box), (160, 120), 1 / 35)   # what the merge's controller gives now
    assert np.allclose(got, expected)
