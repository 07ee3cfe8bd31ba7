"""Evaluate the capture on closed-loop clips of real drawings with known key-point paths.

Each AnimatedDrawings character is deformed as-rigidly-as-possible along generated joint swings
(torchretarget.synthetic.drawn_clips) and rendered; ``torchretarget.track_keypoints`` with its
default options gets the images, the frame-0 joints and the drawing's skeleton (its joint parents;
``--no-skeleton`` leaves them out); the plain method of the paper
(scripts/plain_capture.py, numpy/scipy only) gets the true masks of the same clip. Errors are in %
of the bounding-box diagonal of frame 0's true silhouette: the mean over frames 1.. and key-points,
the largest single error, and the mean on the last frame (the loop closes: drift shows there).

    python scripts/eval_capture.py [--characters char1 char5] [--frames 48] [--variants moderate/paper large/flat]
                                   [--max-size 320] [--true-masks] [--no-skeleton] [--sheets DIR]
                                   [--harness region point]

``--harness``: how the clips are made (``drawn_clip``'s ``joint_region``): ``region`` (default) lets each
joint drive the drawing within 5 % of its larger side rigidly; ``point`` makes the joints single-vertex
ARAP handles (the harness up to issue 10's sixth round). Several: each clip is run under each, in turn.

``--calibrate``: the confidence map refitted on the clips run, one fit per harness given (each on its own
clips: the harnesses make different clips of the same drawings and motions, so a pooled fit would count each
twice and mix the old harness's errors into the new one's map; the installed map is the region harness's).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import pathlib
import sys
import time
import warnings

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# One OpenBLAS thread for numpy and scipy (torch's BLAS is MKL, on torch's own threads): the plain method's
# 153-point solves (scripts/plain_capture.py, numpy/scipy only) took 5x longer with OpenBLAS's two threads
# contending on the shared cores, results equal to round-off. Set here, before numpy is imported: OpenBLAS
# reads it once, when it loads. setdefault: a value already in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402
import torch  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "characters" / "animated-drawings"
VARIANTS = ("moderate/paper", "moderate/flat", "large/paper", "large/flat")


def load_plain():
    spec = importlib.util.spec_from_file_location("plain_capture", pathlib.Path(__file__).with_name("plain_capture.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def errors(pred: np.ndarray, truth: np.ndarray, mask0: np.ndarray):
    """(mean, max, last-frame mean) in % of frame 0's silhouette bounding-box diagonal."""
    ys, xs = np.nonzero(mask0)
    diag = float(np.hypot(xs.max() - xs.min(), ys.max() - ys.min()))
    e = np.linalg.norm(pred - truth, axis=-1) / diag * 100  # (F, K)
    return float(e[1:].mean()), float(e.max()), float(e[-1].mean()), e


HARNESSES = ("region", "point")


def run_case(folder, motion: str, style: str, n_frames: int, max_size, seed: int = 0, plain=None,
             true_masks: bool = False, skeleton: bool = True, harness: str = "region", plain_cache=None):
    """One clip: ours and (when ``plain`` is given) the plain method. Returns a dict of results.

    ``skeleton``: give the tracker the drawing's joint parents (``char_cfg.yaml``), as a user of an
    AnimatedDrawings folder would; otherwise default options only."""
    from torchretarget import track_keypoints
    from torchretarget.core.errors import RetargetError
    from torchretarget.synthetic.drawn_clips import JOINT_REGION, drawn_clip

    clip = drawn_clip(folder, n_frames=n_frames, motion=motion, style=style, seed=seed, max_size=max_size,
                      joint_region=JOINT_REGION if harness == "region" else None)
    truth = clip.keypoints.numpy()
    mask0 = clip.masks[0].numpy()
    out = {"clip": clip}
    options = {"parents": clip.parents} if skeleton else {}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = track_keypoints(clip.images, {n: tuple(map(float, truth[0, k])) for k, n in enumerate(clip.names)},
                                  **options)
        out["ours"] = errors(res.keypoints.double().numpy(), truth, mask0)
        out["ours_kp"] = res.keypoints.double().numpy()
        out["ours_masks"] = res.masks.numpy()
        out["warnings"] = [str(w.message) for w in caught]
        out["calibration"] = calibration_pairs(res, truth)
    except RetargetError as exc:
        out["ours_error"] = str(exc)
    out["ours_s"] = time.perf_counter() - t0
    if true_masks:  # our tracking on the true masks: separates the tracking from the foreground
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = track_keypoints(clip.masks, {n: tuple(map(float, truth[0, k])) for k, n in enumerate(clip.names)},
                                  **options)
        out["true_masks"] = errors(res.keypoints.double().numpy(), truth, mask0)
    if plain is not None:
        t0 = time.perf_counter()
        key = (str(folder), motion, harness, n_frames, max_size, seed)
        if plain_cache is not None and key in plain_cache and np.array_equal(plain_cache[key][0], clip.masks.numpy()):
            kp = plain_cache[key][1]  # the other style of the same clip: the same true masks, the same result
        else:
            kp = plain.plain_track(clip.masks.numpy(), truth[0])
            if plain_cache is not None:
                plain_cache[key] = (clip.masks.numpy(), kp)
        out["plain"] = errors(kp, truth, mask0)
        out["plain_kp"] = kp
        out["plain_s"] = time.perf_counter() - t0
    return out


def calibration_pairs(res, truth: np.ndarray):
    """``(score, true error)`` of every tracked key-point on frames 1.., both as the tracker sees them (the
    error in % of the frame's contour bounding-box diagonal, the tracker's scale)."""
    from torchretarget.track.keypoints import _bbox_diagonal, error_score
    diag = _bbox_diagonal(res.contours).double().numpy()[:, None]  # (F, 1)
    sigma = res.sigma.double() / torch.from_numpy(diag) * 100
    spread = res.spread.double() / torch.from_numpy(diag) * 100
    score = error_score(sigma, spread).numpy()
    err = np.linalg.norm(res.keypoints.double().numpy() - truth, axis=-1) / diag * 100
    return score[1:].ravel(), err[1:].ravel()


def fit_calibration(score: np.ndarray, err: np.ndarray, n_knots: int = 16):
    """The isotonic (non-decreasing) fit of the true errors on the scores, reduced to knots at the scores'
    quantiles: ``((score, expected error), ...)``."""
    from scipy.optimize import isotonic_regression
    order = np.argsort(score)
    x, fit = score[order], isotonic_regression(err[order]).x
    qs = np.quantile(x, np.r_[0.0, np.linspace(0.05, 0.95, n_knots - 3), 0.99, 1.0])
    knots = []
    for q in qs:
        y = float(fit[min(np.searchsorted(x, q), len(x) - 1)])
        if not knots or (q > knots[-1][0] + 1e-9 and y >= knots[-1][1]):
            knots.append((round(float(q), 3), round(y, 3)))
    return tuple(knots)


def contact_sheet(path, clip, tracked, frames=(0, 8, 16, 24, 32, 40, 47)):
    """A row of frames: the true joints (green) and the tracked ones (red), each pair joined by a line."""
    from PIL import ImageDraw

    frames = [f for f in frames if f < len(clip.images)]
    imgs = []
    for f in frames:
        im = _frame_image(clip, f)
        d = ImageDraw.Draw(im)
        for (tx, ty), (px, py) in zip(clip.keypoints[f].numpy(), tracked[f]):
            d.line([(tx, ty), (px, py)], fill=(255, 0, 0), width=1)
            d.ellipse([tx - 2, ty - 2, tx + 2, ty + 2], outline=(0, 160, 0))
            d.ellipse([px - 2, py - 2, px + 2, py + 2], fill=(230, 0, 0))
        d.text((4, 4), f"frame {f}", fill=(0, 0, 0))
        imgs.append(im)
    _save_row(imgs, path)


def _frame_image(clip, f):
    """Frame ``f`` of a drawn clip as a PIL image."""
    from PIL import Image
    return Image.fromarray((clip.images[f].permute(1, 2, 0).numpy() * 255).astype(np.uint8))


def _save_row(imgs, path) -> None:
    """The images side by side in one PNG."""
    from PIL import Image
    w, h = imgs[0].size
    sheet = Image.new("RGB", (w * len(imgs), h), "white")
    for i, im in enumerate(imgs):
        sheet.paste(im, (i * w, 0))
    sheet.save(path)


def worst_sheet(path, r, scale: int = 3, half: int = 60) -> None:
    """Frames around ours' worst error (and plain's worst frame), cropped round ours' worst key-point and
    enlarged: true joints green circles, ours red, plain blue, each joined to the truth by a line."""
    from PIL import Image, ImageDraw

    clip, e = r["clip"], r["ours"][3]
    f0 = int(np.argmax(e.max(1)))
    k0 = int(np.argmax(e[f0]))
    t0, p0 = clip.keypoints[f0, k0].numpy(), r["ours_kp"][f0, k0]
    cx, cy = (t0 + p0) / 2  # the crop holds both the truth and ours
    half = int(max(half, 0.6 * np.linalg.norm(t0 - p0) + 25))
    scale = max(1, int(round(scale * 60 / half)))
    frames = [f for f in (f0 - 4, f0 - 2, f0, f0 + 2) if 0 <= f < len(clip.images)]
    if "plain" in r:
        fp = int(np.argmax(r["plain"][3].max(1)))
        frames += [f for f in (fp,) if f not in frames]
    H, W = clip.images.shape[-2:]
    x0, y0 = int(np.clip(cx - half, 0, max(W - 2 * half, 0))), int(np.clip(cy - half, 0, max(H - 2 * half, 0)))
    imgs = []
    for f in frames:
        im = _frame_image(clip, f)
        im = im.crop((x0, y0, x0 + 2 * half, y0 + 2 * half)).resize((2 * half * scale,) * 2, Image.BICUBIC)
        d = ImageDraw.Draw(im)
        off = np.array([x0, y0])
        truth = (clip.keypoints[f].numpy() - off) * scale
        for kp, colour in ((r.get("plain_kp"), (0, 60, 230)), (r["ours_kp"], (230, 0, 0))):
            if kp is None:
                continue
            for (tx, ty), (px, py) in zip(truth, (kp[f] - off) * scale):
                d.line([(tx, ty), (px, py)], fill=colour, width=2)
                d.ellipse([px - 4, py - 4, px + 4, py + 4], fill=colour)
        for tx, ty in truth:
            d.ellipse([tx - 5, ty - 5, tx + 5, ty + 5], outline=(0, 160, 0), width=2)
        k = int(np.argmax(e[f]))
        d.text((6, 6), f"frame {f}: ours worst {clip.names[k]} {e[f, k]:.1f} %", fill=(0, 0, 0))
        if "plain" in r:
            kp_ = int(np.argmax(r["plain"][3][f]))
            d.text((6, 20), f"plain worst {clip.names[kp_]} {r['plain'][3][f, kp_]:.1f} %", fill=(0, 0, 0))
        imgs.append(im)
    _save_row(imgs, path)


def fmt(e) -> str:
    return f"{e[0]:.2f} / {e[1]:.2f} / {e[2]:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=pathlib.Path, default=DATA, help="folder of the AnimatedDrawings characters")
    ap.add_argument("--characters", nargs="*", default=[f"char{i}" for i in range(1, 7)])
    ap.add_argument("--variants", nargs="*", default=["moderate/paper"], choices=VARIANTS)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--max-size", type=int, default=320, help="larger side of the drawing, pixels")
    ap.add_argument("--true-masks", action="store_true", help="also our tracking on the true masks")
    ap.add_argument("--no-skeleton", action="store_true",
                    help="track without the drawing's joint parents (default options only)")
    ap.add_argument("--calibrate", action="store_true",
                    help="fit the confidence calibration (expected error against the tracker's score) on the clips "
                         "and print its knots: one fit per --harness given, each on that harness's clips (pooled, "
                         "each drawing and motion would count once per harness; the installed map is region's)")
    ap.add_argument("--sheets", type=pathlib.Path, default=None, help="write a contact sheet PNG per clip here")
    ap.add_argument("--harness", nargs="+", default=["region"], choices=HARNESSES,
                    help="how joints drive the clip: region (default) or point (single-vertex handles, the old harness)")
    args = ap.parse_args(argv)
    args.harness = list(dict.fromkeys(args.harness))  # a harness named twice runs once
    if not args.data.is_dir():
        print(f"error: {args.data}: no such folder (the AnimatedDrawings characters)", file=sys.stderr)
        return 2
    plain = load_plain()
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; {args.frames} frames, "
          f"drawings scaled to <= {args.max_size} px")
    print("errors in % of the bbox diagonal: mean / max / last frame\n")
    extra = " ours on true masks |" if args.true_masks else ""
    print("| character | clip | harness | default capture | plain method |" + extra + " ours s | plain s |")
    print("|---|---|---|---|---|" + ("---|" if args.true_masks else "") + "---|---|")
    if args.sheets:
        args.sheets.mkdir(parents=True, exist_ok=True)
    pairs, plain_cache = {h: [] for h in args.harness}, {}  # harness -> (character, scores, errors) per clip
    for name in args.characters:
        plain_cache.clear()
        for variant in args.variants:
            motion, style = variant.split("/")
            for harness in args.harness:
                r = run_case(args.data / name, motion, style, args.frames, args.max_size, plain=plain,
                             true_masks=args.true_masks, skeleton=not args.no_skeleton, harness=harness,
                             plain_cache=plain_cache)
                ours = fmt(r["ours"]) if "ours" in r else f"fails: {r['ours_error'][:90]}"
                tm = f" {fmt(r['true_masks'])} |" if args.true_masks else ""
                print(f"| {name} | {variant} | {harness} | {ours} | {fmt(r['plain'])} |{tm} {r['ours_s']:.1f} | "
                      f"{r['plain_s']:.1f} |", flush=True)
                if args.sheets and "ours_kp" in r:
                    tag = "" if harness == "region" else "_point"
                    contact_sheet(args.sheets / f"{name}_{motion}_{style}{tag}.png", r["clip"], r["ours_kp"])
                    worst_sheet(args.sheets / f"{name}_{motion}_{style}{tag}_worst.png", r)
                if "calibration" in r:
                    pairs[harness].append((name, *r["calibration"]))
    if args.calibrate:
        for harness, clips in pairs.items():
            if clips:
                report_calibration(clips, harness)
            else:
                print(f"\ncalibration, {harness} harness: no clip was tracked", file=sys.stderr)
    return 0


def report_calibration(pairs, harness: str = "region") -> None:
    """Print the knots fitted on ``pairs`` (``(character, scores, true errors)`` per clip, of one harness) and how
    well the current and the refitted expected errors rank the true ones (in-sample, and refitted leaving each
    character out)."""
    from scipy.stats import pearsonr, spearmanr

    from torchretarget.track.keypoints import _CONFIDENCE_SCALE, _CALIBRATION
    score = np.concatenate([p[1] for p in pairs])
    err = np.concatenate([p[2] for p in pairs])
    who = np.concatenate([[p[0]] * len(p[1]) for p in pairs])
    knots = fit_calibration(score, err)

    def expect(kn, s):
        x, y = np.asarray(kn).T
        return np.where(s > x[-1], s * y[-1] / x[-1], np.interp(s, x, y))

    held = np.empty_like(err)
    for name in np.unique(who):  # (one character: nothing is left to fit on, the row is left out)
        m = who == name
        held[m] = expect(fit_calibration(score[~m], err[~m]), score[m]) if (~m).any() else np.nan
    now = expect(_CALIBRATION, score)
    print(f"\ncalibration on {len(err)} tracked key-points ({len(pairs)} clips, {harness} harness): true error mean "
          f"{err.mean():.2f} %, {(err > 3).mean() * 100:.1f} % of them over 3 %")
    for label, e in (("installed map", now), ("refitted", expect(knots, score)), ("refitted, leave one character out", held)):
        if np.isnan(e).any():
            continue
        conf = np.exp(-e / _CONFIDENCE_SCALE)
        print(f"  {label}: confidence vs error Spearman {spearmanr(conf, err)[0]:.3f}, Pearson {pearsonr(conf, err)[0]:.3f}; "
              f"expected vs error mean |diff| {np.abs(e - err).mean():.2f} %; flagged (< 0.3) {int((conf < 0.3).sum())}, "
              f"of them off by > 3 %: {int(((conf < 0.3) & (err > 3)).sum())} (all off by > 3 %: {int((err > 3).sum())})")
    print("_CALIBRATION = " + repr(knots) + f"  # {harness} harness")


if __name__ == "__main__":
    sys.exit(main())
