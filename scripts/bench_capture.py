"""Benchmark: capturing a 100-frame clip (foreground, contours, shape-context matching, TPS, tracking).

Target (issue 2): a 100-frame clip captured in under 2 s on 2 cores. The reference measured in the
same run is the same tracking done pair by pair (unbatched), which is what a straightforward port of
the paper's MATLAB loop does.

    python scripts/bench_capture.py [--frames 100] [--size 256] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as torchretarget sets it on import; before torch loads
import torch  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from torchretarget.config import config_from_data
    from torchretarget.pipelines.cartoon import capture, foreground_options, match_options
    from torchretarget.contour.extract import outer_contours
    from torchretarget.image.foreground import foreground_masks
    from torchretarget.match.shape_match import match_shapes
    from torchretarget.synthetic.cartoon import synthetic_cartoon
    from torchretarget.warp.tps import tps_transform

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    cfg = config_from_data({"task": "cartoon", "run": {"progress": False},
                            "source": {"synthetic": {"n_frames": args.frames, "width": args.size,
                                                     "height": args.size}}})
    clip = synthetic_cartoon(n_frames=args.frames, width=args.size, height=args.size)
    images = clip.images

    def ours():
        masks = foreground_masks(images, **foreground_options(cfg.capture.foreground))
        contours = outer_contours(masks, n_points=cfg.capture.contour.n_points)
        from torchretarget.track.keypoints import track_contours
        tr = cfg.capture.tracking
        return track_contours(contours, masks, clip.joints[0], anchor=tr.anchor, anchor_weight=tr.anchor_weight,
                              keep_inside=tr.keep_inside, **match_options(cfg.capture))

    def per_pair():
        masks = foreground_masks(images, **foreground_options(cfg.capture.foreground))
        contours = outer_contours(masks, n_points=cfg.capture.contour.n_points)
        kp = clip.joints[0][None]
        opts = match_options(cfg.capture)
        for f in range(1, args.frames):
            m = match_shapes(contours[f - 1:f], contours[f:f + 1], **opts)
            kp = tps_transform(m.tps, kp)
            match_shapes(contours[:1], contours[f:f + 1], **opts)  # the anchor match, as ours does
        return kp

    ours()  # warm-up
    t_ours, t_ref = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter(); result = ours(); t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter(); per_pair(); t_ref.append(time.perf_counter() - t0)
    _, _, _, _, timings = capture(cfg, progress=False)
    ours_s, ref_s = statistics.median(t_ours), statistics.median(t_ref)
    diag = float((result.contours[0].amax(0) - result.contours[0].amin(0)).norm())
    err = float((result.keypoints - clip.joints).norm(dim=-1).mean()) / diag * 100
    print(f"clip: {args.frames} frames of {args.size}x{args.size}, {clip.joints.shape[1]} key-points")
    print("stages (one run): " + ", ".join(f"{k} {v:.3f}s" for k, v in timings.items()))
    print(f"capture, batched (ours):     {ours_s:.3f} s   target < 2 s: {'OK' if ours_s < 2 else 'MISSED'}")
    print(f"capture, pair by pair (ref): {ref_s:.3f} s")
    print(f"ratio ref/ours: {ref_s / ours_s:.1f}x   mean key-point error {err:.2f}% of the bbox diagonal")


if __name__ == "__main__":
    main()
