import numpy as np
import pytest

from protocol.auth import RequestVerifier, make_request
from service.config import MergeConfig, RcConfig, SourceConfig, load_config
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
])
def test_bad_values_name_the_field(bad, match):
    with pytest.raises(ValueError, match=match):
        load_config(env={}, overrides=bad)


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
