"""`oavat prototype build IMAGE... -o target.npz`: the offline target prototype (paper Eq. 2-3).

    oavat prototype build person.png -o target.npz                # segment, crop, flip, describe
    oavat prototype build person.jpg --box 120,200,80,240 -o t.npz  # choose among several people
    oavat prototype build cutout.png -o t.npz                     # PNG alpha = the target's mask

With several images, each contributes its reference feature and its flips (the first is the
reference, the others are extra views, aggregated as Eq. 3). Errors name the image and the
reason: unreadable file, no candidate of the category, several equally likely candidates.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np

from algorithms.perception.prototype import AmbiguousTargetError, NoTargetError, build_prototype
from algorithms.perception.segmenter import Segmenter
from algorithms.types import Candidate
from workers.components import DESCRIPTORS, decode_reference, make_descriptor, make_segmenter


class _EachImageItsTarget:
    """The segmenter `build_prototype` sees: an image that comes with its cut-out (``aux``, a
    Candidate) is its own target; the others go to the real segmenter (none when every image
    names its target, or when --box does for the first)."""

    def __init__(self, segmenter: Optional[Segmenter]) -> None:
        self.segmenter = segmenter

    def segment(self, image_rgb: np.ndarray, aux: Any = None) -> list[Candidate]:
        if isinstance(aux, Candidate):
            return [aux]
        return [] if self.segmenter is None else self.segmenter.segment(image_rgb)


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="oavat prototype build", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("images", nargs="+", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True)
    p.add_argument("--box", default=None, help="cx,cy,w,h of the target in the first image (px)")
    p.add_argument("--segmenter", default="ssd", choices=["ssd", "yoloe"])
    p.add_argument("--segmenter-weights", default="")
    p.add_argument("--descriptor", default="hsv", choices=list(DESCRIPTORS))
    p.add_argument("--descriptor-weights", default="")
    p.add_argument("--no-augment", action="store_true", help="no flip augmentation (ablation)")
    args = p.parse_intermixed_args(argv)   # images may come before and after the options
    box = None
    if args.box:
        try:
            box = np.array([float(v) for v in args.box.split(",")])
            assert box.shape == (4,)
        except (ValueError, AssertionError):
            p.error(f"--box takes cx,cy,w,h, got {args.box!r}")
    refs = []
    for path in args.images:
        try:
            refs.append(decode_reference(path.read_bytes()))
        except OSError as exc:
            print(f"oavat prototype: cannot read {path}: {exc.strerror}", file=sys.stderr)
            return 2
        except ValueError as exc:
            print(f"oavat prototype: {path}: {exc}", file=sys.stderr)
            return 2
    if box is not None and refs[0][1] is not None:
        print(f"oavat prototype: {args.images[0]} is a cut-out (its alpha is the target): --box would "
              "name the target a second time; give one or the other", file=sys.stderr)
        return 2
    try:
        descriptor = make_descriptor(args.descriptor, args.descriptor_weights)
    except (ValueError, OSError, ImportError, RuntimeError) as exc:
        print(f"oavat prototype: descriptor {args.descriptor!r} unavailable: {exc}", file=sys.stderr)
        return 2
    # a segmenter only for the images that do not name their target (no cut-out; the first: no --box)
    needs_segmenter = (box is None and refs[0][1] is None) or any(t is None for _, t in refs[1:])
    try:
        segmenter = make_segmenter(args.segmenter, args.segmenter_weights) if needs_segmenter else None
    except (ValueError, OSError, ImportError, RuntimeError, cv2.error) as exc:
        print(f"oavat prototype: segmenter {args.segmenter!r} unavailable: {exc}\n"
              "  (give --box cx,cy,w,h, or cut-out PNGs whose alpha is the target)", file=sys.stderr)
        return 2
    rgb0, cut0 = refs[0]
    extra = list(refs[1:])  # (image, its own cut-out or None): each view keeps its own mask

    try:
        proto = build_prototype(rgb0, _EachImageItsTarget(segmenter), descriptor, box=box, aux=cut0,
                                augment=not args.no_augment, extra_views=(lambda _ref: extra) if extra else None,
                                views_required=True)
    except (AmbiguousTargetError, NoTargetError) as exc:  # the image is fine, the target is not clear
        view = getattr(exc, "view", None)
        image = args.images[0] if view is None else args.images[1 + view]
        hint = "" if view is None else " (an extra view: give a cut-out PNG whose alpha is the target, or leave it out)"
        print(f"oavat prototype: {image}: {exc}{hint}", file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"oavat prototype: {exc}", file=sys.stderr)
        return 2
    out = args.output if args.output.suffix == ".npz" else args.output.with_name(args.output.name + ".npz")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".part.npz")
        proto.save(tmp)
        os.replace(tmp, out)
    except OSError as exc:
        print(f"oavat prototype: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}: {proto.descriptor_name}, {proto.dim}-D, "
          f"{proto.metadata.get('n_aug', 0)} augmented views, target box {proto.metadata.get('ref_box')}")
    return 0
