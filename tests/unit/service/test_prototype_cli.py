"""`oavat prototype build`: a cut-out PNG, an image with no person, and garbage bytes."""
import cv2
import numpy as np

from algorithms.perception.prototype import Prototype
from service.prototype_cli import main


def test_cutout_no_target_and_garbage(tmp_path, capsys):
    cut = np.zeros((128, 64, 4), np.uint8)
    cut[14:114, 18:46, :3] = (40, 40, 200)
    cut[14:114, 18:46, 3] = 255
    cv2.imwrite(str(tmp_path / "cut.png"), cut)
    assert main([str(tmp_path / "cut.png"), "-o", str(tmp_path / "t.npz")]) == 0
    proto = Prototype.load(tmp_path / "t.npz")
    assert proto.dim > 0 and abs(float(np.linalg.norm(proto.vector)) - 1.0) < 1e-5
    assert proto.metadata["n_aug"] == 2 and proto.metadata["has_mask"]

    cv2.imwrite(str(tmp_path / "empty.jpg"), np.full((240, 320, 3), 90, np.uint8))
    assert main([str(tmp_path / "empty.jpg"), "-o", str(tmp_path / "e.npz")]) == 3
    assert "no candidate" in capsys.readouterr().err

    (tmp_path / "bad.png").write_bytes(b"garbage!")
    assert main([str(tmp_path / "bad.png"), "-o", str(tmp_path / "b.npz")]) == 2
    assert "could not be decoded" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.png"), "-o", str(tmp_path / "m.npz")]) == 2
