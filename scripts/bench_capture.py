"""Benchmark: capturing a 100-frame clip (foreground, contours, shape-context matching, TPS, tracking).

Target (issue 2): a 100-frame clip captured in under 2 s on 2 cores. The reference measured in the
same run is the same tracking done pair by pair (unbatched), which is what a straightforward port of
the paper's MATLAB loop does.

Target (issue 10): the whole capture from masks (contours, matching, TPS, tracking with the frame-0
anchor) costs per frame at most a fifth of OpenCV's ``ShapeContextDistanceExtractor.computeDistance``
per pair (150 points, 5x12 bins, 3 iterations), on 524 x 332 masks, measured in the same run (OpenCV
in a child process, as in bench_shape_context.py; skipped when OpenCV is absent).

    python scripts/bench_capture.py [--frames 100] [--size 256] [--repeats 3] [--mask-frames 48]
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
    ap.add_argument("--mask-frames", type=int, default=48, help="frames of the 524x332 clip of the per-frame figure")
    args = ap.parse_args()
    per_frame_vs_opencv(args.mask_frames, args.repeats)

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


def per_frame_vs_opencv(n_frames: int, repeats: int) -> None:
    """Issue 10's figure: capture from masks per frame against OpenCV's computeDistance per pair."""
    import importlib.util
    import pathlib
    import sys
    import warnings

    import numpy as np

    from torchretarget.contour.extract import outer_contours
    from torchretarget.image.foreground import foreground_masks
    from torchretarget.synthetic.cartoon import synthetic_cartoon
    from torchretarget.track.keypoints import track_contours

    clip = synthetic_cartoon(n_frames=n_frames, width=524, height=332)
    masks = foreground_masks(clip.images)
    kp = clip.joints[0]

    def from_masks():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return track_contours(outer_contours(masks, n_points=150), masks, kp, anchor="first")

    from_masks()  # warm-up (compiled kernels load)
    t0 = time.perf_counter(); contours = outer_contours(masks, n_points=150)
    t_contours = time.perf_counter() - t0
    have_cv = importlib.util.find_spec("cv2") is not None
    if have_cv:
        spec = importlib.util.spec_from_file_location("bench_shape_context",
                                                      pathlib.Path(__file__).with_name("bench_shape_context.py"))
        bsc = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(bsc)
        a, b = contours[n_frames // 2 - 1].double().numpy(), contours[n_frames // 2].double().numpy()
    # rounds alternate ours and OpenCV so that both see the same load (the machine is shared): the
    # figure is the median of the per-round ratios
    ours, cv, ratios, cpu_ratios = [], [], [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        from_masks()
        ours.append((time.perf_counter() - t0) / n_frames)
        ours_cpu = (time.process_time() - c0) / n_frames
        if have_cv:
            wall, cpu, _, _ = bsc.time_opencv(a, b, 5)
            cv.append(wall)
            ratios.append(wall / ours[-1])
            cpu_ratios.append(cpu / ours_cpu)
    print(f"capture from masks, {n_frames} frames of 524x332: {1e3 * statistics.median(ours):.2f} ms/frame "
          f"(contours {1e3 * t_contours / n_frames:.2f} ms/frame; rounds "
          + ", ".join(f"{1e3 * t:.2f}" for t in ours) + ")")
    if not have_cv:
        print('OpenCV is missing (pip install "opencv-contrib-python-headless<5"): no ratio measured')
        return
    ratio = statistics.median(ratios)
    print(f"OpenCV computeDistance, one consecutive pair of the same clip: {1e3 * statistics.median(cv):.2f} ms/pair "
          f"(rounds " + ", ".join(f"{1e3 * t:.1f}" for t in cv) + ")")
    print(f"ratio OpenCV per pair / ours per frame: {ratio:.1f}x (rounds " + ", ".join(f"{r:.1f}" for r in ratios)
          + f")   target >= 5x: {'OK' if ratio >= 5 else 'MISSED'}")
    print(f"same in CPU time (all threads; less sensitive to other jobs): {statistics.median(cpu_ratios):.1f}x (rounds "
          + ", ".join(f"{r:.1f}" for r in cpu_ratios) + ")")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
