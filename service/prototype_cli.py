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
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from algorithms.perception.prototype import AmbiguousTargetError, NoTargetError, build_prototype
from algorithms.perception.segmenter import GivenTarget
from workers.components import DESCRIPTORS, decode_reference, make_descriptor, make_segmenter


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
    args = p.parse_args(argv)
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
    descriptor = make_descriptor(args.descriptor, args.descriptor_weights)
    needs_segmenter = box is None and any(t is None for _, t in refs)
    try:
        segmenter = make_segmenter(args.segmenter, args.segmenter_weights) if needs_segmenter else None
    except (ValueError, FileNotFoundError, ImportError) as exc:
        print(f"oavat prototype: segmenter {args.segmenter!r} unavailable: {exc}\n"
              "  (give --box cx,cy,w,h, or a cut-out PNG whose alpha is the target)", file=sys.stderr)
        return 2
    rgb0, cut0 = refs[0]
    extra = [(rgb, None) for rgb, _ in refs[1:]]

    def extra_views(_ref):
        return extra

    try:
        seg0 = GivenTarget(cut0) if cut0 is not None else segmenter
        proto = build_prototype(rgb0, seg0, descriptor, box=box if cut0 is None else None,
                                augment=not args.no_augment, extra_views=extra_views if extra else None)
    except (AmbiguousTargetError, NoTargetError) as exc:  # the image is fine, the target is not clear
        print(f"oavat prototype: {args.images[0]}: {exc}", file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"oavat prototype: {exc}", file=sys.stderr)
        return 2
    proto.save(args.output)
    print(f"wrote {args.output}: {proto.descriptor_name}, {proto.dim}-D, "
          f"{proto.metadata.get('n_aug', 0)} augmented views, target box {proto.metadata.get('ref_box')}")
    return 0
