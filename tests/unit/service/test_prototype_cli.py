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


def _cutout(path, size, rect, colour):
    img = np.zeros((*size, 4), np.uint8)
    y0, y1, x0, x1 = rect
    img[y0:y1, x0:x1, :3] = colour
    img[y0:y1, x0:x1, 3] = 255
    cv2.imwrite(str(path), img)


def test_each_image_keeps_its_own_cutout(tmp_path, capsys):
    from algorithms.perception.descriptor import HSVStripeDescriptor
    from algorithms.perception.prototype import aggregate_prototype, flip_candidate
    from workers.components import decode_reference

    _cutout(tmp_path / "a.png", (128, 64), (14, 114, 18, 46), (40, 40, 200))
    _cutout(tmp_path / "b.png", (120, 90), (20, 110, 30, 70), (200, 60, 40))   # another size and place
    assert main([str(tmp_path / "a.png"), str(tmp_path / "b.png"), "-o", str(tmp_path / "ab")]) == 0
    assert "wrote " + str(tmp_path / "ab.npz") in capsys.readouterr().out    # the file that was written
    got = Prototype.load(tmp_path / "ab.npz").vector
    # Eq. 3 by hand, each view described on its own mask
    d = HSVStripeDescriptor()
    feats = []
    for name in ("a.png", "b.png"):
        rgb, cut = decode_reference((tmp_path / name).read_bytes())
        feats.append(d.describe(rgb, [cut])[0])
        for ax in ("h", "v"):
            fi, fc = flip_candidate(rgb, cut, ax)
            feats.append(d.describe(fi, [fc])[0])
    want = aggregate_prototype(feats[0], np.stack(feats[1:]))
    np.testing.assert_allclose(got, want, atol=1e-5)
    # a box for a cut-out names the target twice: refused; a missing output folder is made
    assert main([str(tmp_path / "a.png"), "--box", "5,5,4,4", "-o", str(tmp_path / "x.npz")]) == 2
    assert "--box" in capsys.readouterr().err
    assert main([str(tmp_path / "a.png"), "-o", str(tmp_path / "new" / "dir" / "t.npz")]) == 0
    assert (tmp_path / "new" / "dir" / "t.npz").is_file()


def test_missing_or_corrupt_descriptor_weights_are_clear_errors(tmp_path, capsys):
    _cutout(tmp_path / "a.png", (128, 64), (14, 114, 18, 46), (40, 40, 200))
    assert main([str(tmp_path / "a.png"), "--descriptor", "dinov3", "-o", str(tmp_path / "t.npz")]) == 2
    assert "descriptor 'dinov3' unavailable" in capsys.readouterr().err
    (tmp_path / "w.pth").write_text("not a checkpoint")
    assert main([str(tmp_path / "a.png"), "--descriptor", "dinov3", "--descriptor-weights", str(tmp_path / "w.pth"),
                 "-o", str(tmp_path / "t.npz")]) == 2
    assert "descriptor 'dinov3' unavailable" in capsys.readouterr().err


def test_a_prototype_file_that_is_not_one_is_a_value_error(tmp_path):
    import pytest

    (tmp_path / "empty.npz").write_bytes(b"")
    (tmp_path / "text.npz").write_text("hello")
    for name in ("empty.npz", "text.npz"):
        with pytest.raises(ValueError, match="cannot be read"):
            Prototype.load(tmp_path / name)
    np.savez(tmp_path / "partial.npz", vector=np.ones(3, np.float32))
    with pytest.raises(ValueError, match="lacks key 'descriptor_name'"):
        Prototype.load(tmp_path / "partial.npz")
    with pytest.raises(FileNotFoundError):
        Prototype.load(tmp_path / "none.npz")


def test_an_extra_image_without_its_target_is_named_not_dropped(tmp_path, capsys):
    _cutout(tmp_path / "a.png", (128, 64), (14, 114, 18, 46), (40, 40, 200))
    cv2.imwrite(str(tmp_path / "empty.jpg"), np.full((240, 320, 3), 90, np.uint8))
    # images may also follow the options
    assert main([str(tmp_path / "a.png"), "-o", str(tmp_path / "t.npz"), str(tmp_path / "empty.jpg")]) == 3
    err = capsys.readouterr().err
    assert str(tmp_path / "empty.jpg") in err and "no candidate" in err and "extra view" in err
    assert not (tmp_path / "t.npz").exists()


def test_a_photo_is_turned_upright_by_its_exif_orientation_and_16_bit_is_read(tmp_path):
    from workers.components import decode_reference

    ok, jpg = cv2.imencode(".jpg", np.full((100, 60, 3), 128, np.uint8))   # 60 wide, 100 high
    assert ok
    jpg = jpg.tobytes()
    # an APP1 Exif segment right after SOI: little-endian TIFF, one IFD entry, Orientation (0x0112) = 6
    tiff = b"II*\x00\x08\x00\x00\x00" + b"\x01\x00" + b"\x12\x01\x03\x00\x01\x00\x00\x00\x06\x00\x00\x00" + b"\x00" * 4
    app1 = b"Exif\x00\x00" + tiff
    rotated = jpg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpg[2:]
    rgb, cut = decode_reference(rotated)
    assert rgb.shape == (60, 100, 3) and cut is None     # rotated 90 degrees: upright
    deep = np.zeros((50, 30, 4), np.uint16)
    deep[10:40, 5:25] = 65535
    cv2.imwrite(str(tmp_path / "deep.png"), deep)
    rgb, cut = decode_reference((tmp_path / "deep.png").read_bytes())
    assert rgb.dtype == np.uint8 and rgb.max() == 255 and cut is not None and cut.mask.sum() == 600
