import numpy as np
import pytest

from protocol.auth import RequestVerifier, make_request
from service.config import RcConfig, SourceConfig, load_config
from service.rc import to_rc


def test_layering_file_env_overrides(tmp_path):
    f = tmp_path / "oavat.toml"
    f.write_text('vehicle = "alpha"\n[merge]\ntrack_timeout_s = 0.5\n[source]\nkind = "udp"\nport = 5000\n')
    cfg = load_config(f, env={"OAVAT_SOURCE__PORT": "6000"}, overrides={"merge.track_timeout_s": 0.2})
    assert cfg.vehicle == "alpha" and cfg.source.kind == "udp"
    assert cfg.source.port == 6000 and cfg.merge.track_timeout_s == 0.2


@pytest.mark.parametrize("bad,match", [
    ({"merge.track_timeout_s": -1.0}, "track_timeout_s"),
    ({"source.kind": "webcam"}, "source.kind"),
    ({"vehicle": "Bad/Name"}, "vehicle"),
    ({"merge.nonsense": 1}, "nonsense"),
    ({"merge.land_after_no_video_s": "inf"}, "finite"),              # would switch the fail-safe off
    ({"merge.hover_after_no_video_s": 5.0}, "hover first, then land"),
    ({"merge.track_timeout_s": "abc"}, "MergeConfig.track_timeout_s: cannot read 'abc'"),
    ({"source.port": "11111.5"}, "SourceConfig.port: .*whole number"),
    ({"auto_arm": "ture"}, "ServiceConfig.auto_arm: .*true/false"),
    ({"workers.descriptor": "dinov3"}, "needs workers.descriptor_weights"),
    ({"workers.segmenter": "yoloe"}, "needs workers.segmenter_weights"),
    ({"workers.tracker": "ortrack"}, "needs workers.ortrack_project"),
    ({"workers.tracker": "siamrpn"}, "workers.tracker"),
])
def test_bad_values_name_the_field(bad, match):
    with pytest.raises(ValueError, match=match):
        load_config(env={}, overrides=bad)


@pytest.mark.parametrize("toml,match", [
    ('[operator]\nsecret = 12345\n', "OperatorConfig.secret: expected a string"),
    ('auto_arm = 1\n', "ServiceConfig.auto_arm: expected true or false"),
    ('[workers]\nframe_width = 320.5\n', "WorkersConfig.frame_width: expected a whole number"),
    ('[workers]\nplanner_ddim_steps = true\n', "planner_ddim_steps: expected a whole number"),
    ('[source]\nhost = 5\n', "SourceConfig.host: expected a string"),
    ('[merge]\nslew_v = "fast"\n', "MergeConfig.slew_v: cannot read"),
    ('listen = [5]\n', "ServiceConfig.listen: expected a list of strings"),
    ('[source]\nport = 70000\n', "SourceConfig.port must be a port"),
    ('[source]\ntello_state_port = 0\n', "SourceConfig.tello_state_port must be a port"),
    ('bus_mode = "bogus"\n', "bus mode must be peer, client or router"),
    ('listen = ["127.0.0.1:7447"]\n', "endpoint must look like"),
    ('[workers]\nrestart_backoff_s = 20.0\n', "restart_backoff_s .* must be <="),
    ('[operator]\nmax_clock_skew_s = 1e12\n', "max_clock_skew_s must be <= 300"),
    ('[operator]\nsecret = "short"\n', "at least 16 characters"),
])
def test_toml_values_of_the_wrong_type_or_range_are_refused_naming_the_option(tmp_path, toml, match):
    f = tmp_path / "oavat.toml"
    f.write_text(toml)
    with pytest.raises(ValueError, match=match):
        load_config(f, env={})


def test_toml_numbers_and_lists_become_the_options_types(tmp_path):
    f = tmp_path / "oavat.toml"
    f.write_text('listen = [" tcp/127.0.0.1:7447 ", ""]\n[workers]\nframe_width = 320.0\n[merge]\nslew_v = 2\n')
    cfg = load_config(f, env={}, overrides={"connect": "tcp/10.0.0.1:7447, tcp/10.0.0.2:7447"})
    assert cfg.workers.frame_width == 320 and type(cfg.workers.frame_width) is int
    assert cfg.merge.slew_v == 2.0 and type(cfg.merge.slew_v) is float
    assert cfg.listen == ("tcp/127.0.0.1:7447",) and cfg.connect == ("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447")


def test_a_file_source_must_exist(tmp_path):
    with pytest.raises(FileNotFoundError, match="source.path: no such video file"):
        load_config(env={}, overrides={"source.kind": "file", "source.path": str(tmp_path / "none.mp4")})


def test_oavat_variables_that_are_not_options_are_left_alone(tmp_path):
    # OAVAT_CONFIG is read by oavat-serve itself (the systemd unit sets it); a script's own
    # OAVAT_* variable is none of ours either
    cfg = load_config(env={"OAVAT_CONFIG": "/etc/oavat/oavat.toml", "OAVAT_DINOV3_WEIGHTS": "x.pth",
                           "OAVAT_LOG_LEVEL": "DEBUG", "OAVAT_VEHICLE": "bravo", "OAVAT_MERGE__SLEW_V": "2"})
    assert cfg.vehicle == "bravo" and cfg.merge.slew_v == 2.0
    with pytest.raises(ValueError, match="unknown option MergeConfig.slew"):
        load_config(env={"OAVAT_MERGE__SLEW": "2"})


def test_worker_weights_must_exist_and_reach_the_workers(tmp_path):
    from service.daemon import worker_commands

    with pytest.raises(FileNotFoundError, match="descriptor_weights: file not found"):
        load_config(env={}, overrides={"workers.descriptor": "dinov3", "workers.descriptor_weights": "/no/such.pth"})
    w = tmp_path / "dinov3.pth"
    w.write_bytes(b"x")
    cfg = load_config(env={}, overrides={"workers.descriptor": "dinov3", "workers.descriptor_weights": str(w)})
    argv = worker_commands(cfg, "ssd")
    for name in ("detection", "tracking"):  # the tracker's appearance term needs the same descriptor
        joined = " ".join(argv[name])
        assert f"--descriptor dinov3 --descriptor-weights {w}" in joined, joined


def test_the_planner_s_ddim_steps_reach_its_worker():
    from service.daemon import worker_commands

    assert "--ddim-steps" not in worker_commands(load_config(env={}), "ssd")["planner"]  # the checkpoint's own
    argv = worker_commands(load_config(env={"OAVAT_WORKERS__PLANNER_DDIM_STEPS": "4"}), "ssd")["planner"]
    assert argv[argv.index("--ddim-steps") + 1] == "4"
    with pytest.raises(ValueError, match="planner_ddim_steps"):
        load_config(env={}, overrides={"workers.planner_ddim_steps": -1})


def test_missing_config_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "nope.toml", env={})


def test_file_source_needs_path():
    with pytest.raises(ValueError, match="path"):
        SourceConfig(kind="file")


def test_rc_mapping_order_signs_and_clipping():
    cfg = RcConfig(full_scale_v=1.0, full_scale_vz=0.5, full_scale_yaw=1.0)
    assert to_rc(np.array([0.5, -0.25, 0.25, 0.1]), cfg) == (-25, 50, 50, 10)
    assert to_rc(np.array([9, 9, -9, -9.0]), cfg) == (100, 100, -100, -100)
    with pytest.raises(ValueError):
        to_rc(np.array([np.nan, 0, 0, 0]), cfg)


def test_operator_credentials():
    v = RequestVerifier("s3cret", max_skew_s=30)
    good = make_request("arm", "s3cret")
    assert v.verify(good) is None
    assert v.verify(good) == "replayed request"
    assert v.verify(make_request("arm", "wrong")) == "bad credential"
    assert "time off" in v.verify(make_request("arm", "s3cret", wall=0.0))
    import msgspec
    assert v.verify(msgspec.structs.replace(make_request("arm", "s3cret"), auth="")) == "missing credential"
    tampered = msgspec.structs.replace(make_request("status", "s3cret"), op="estop")
    assert v.verify(tampered) == "bad credential"
    assert "no operator secret" in RequestVerifier("").verify(make_request("arm", ""))


def test_the_documented_example_config_loads():
    from pathlib import Path

    example = Path(__file__).resolve().parents[3] / "deploy" / "oavat.example.toml"
    cfg = load_config(example, env={"OAVAT_CONFIG": str(example)})   # as the systemd unit runs it
    assert cfg.workers.tracker == "dcf" and cfg.merge.hover_after_no_video_s < cfg.merge.land_after_no_video_s


def test_the_peek_switch_reaches_the_tracking_worker():
    import argparse

    from service.daemon import worker_commands
    from workers.tracking import _args

    assert "--no-peek" not in worker_commands(load_config(env={}), "ssd")["tracking"]   # on by default
    argv = worker_commands(load_config(env={"OAVAT_WORKERS__PEEK": "false"}), "ssd")["tracking"]
    assert "--no-peek" in argv
    p = argparse.ArgumentParser()
    _args(p)
    assert p.parse_args([]).peek and not p.parse_args(["--no-peek"]).peek


def test_a_misspelt_top_level_variable_is_warned_about_not_silently_ignored(caplog):
    with caplog.at_level("WARNING", logger="service.config"):
        cfg = load_config(env={"OAVAT_TELEMETRY_HZZ": "50", "OAVAT_DINOV3_WEIGHTS": "x.pth"})
    assert cfg.telemetry_hz == 10.0
    assert "OAVAT_TELEMETRY_HZZ is not a configuration option (did you mean OAVAT_TELEMETRY_HZ?)" in caplog.text
    assert "DINOV3" not in caplog.text   # a tool's own variable, nothing like an option
