#!/usr/bin/env python3
"""Reference calibrations of a two-camera checkerboard set, for comparison with handrig-calibrate.

mrcal 2.2 (mrcal-calibrate-cameras, its defaults: outlier rejection, regularisation, a two-parameter board
warp) on a corners cache (handrig's detections, from `handrig-calibrate run --corners-out`: mrgingham finds
square grids only), and OpenCV's usual recipe: findChessboardCorners + cornerSubPix(11x11) as OpenCV's
stereo_calib sample, calibrateCamera per camera, stereoCalibrate with the intrinsics fixed. Prints one JSON
object: {"mrcal": {...}, "opencv": {...}}, each with per-camera fx fy cx cy, the baseline, RMS and views.
Run with the system python (/usr/bin/python3: python3-mrcal, python3-opencv).
"""
import argparse
import glob
import json
import os
import re
import subprocess
import sys

import numpy as np


def run_mrcal(args, globs):
    import mrcal

    os.makedirs(args.outdir, exist_ok=True)
    cmd = ["mrcal-calibrate-cameras", "--corners-cache", args.corners, "--lensmodel", args.lensmodel,
           "--focal", str(args.focal), "--object-spacing", str(args.spacing), "--object-width-n",
           str(args.width_n), "--object-height-n", str(args.height_n), "--outdir", args.outdir]
    if args.no_warp:
        cmd.append("--skip-calobject-warp-solve")
    cmd += globs
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stdout + p.stderr)
        raise SystemExit(f"mrcal-calibrate-cameras failed ({p.returncode})")
    text = p.stdout + p.stderr
    outliers = re.search(r"Noutliers: (\d+) out of (\d+)", text)
    cams = []
    models = [mrcal.cameramodel(os.path.join(args.outdir, f"camera-{i}.cameramodel")) for i in range(len(globs))]
    for m in models:
        _, intr = m.intrinsics()
        cams.append({"fx": intr[0], "fy": intr[1], "cx": intr[2], "cy": intr[3],
                     "distortion": [float(x) for x in intr[4:]]})
    centres = [m.extrinsics_Rt_toref()[3, :] for m in models]
    opt = models[0].optimization_inputs()
    warp = opt.get("calobject_warp")
    views = int(np.array(opt["indices_frame_camintrinsics_camextrinsics"]).shape[0])
    # Per corner, as handrig reports it: sqrt(mean(dx^2 + dy^2)) over the inliers.
    r = mrcal.residuals_chessboard(opt)
    rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    return {"cameras": cams, "baseline": float(np.linalg.norm(centres[1] - centres[0])), "rms_px": rms,
            "outliers": int(outliers.group(1)) if outliers else None,
            "points": int(outliers.group(2)) if outliers else None,
            "calobject_warp": None if warp is None else [float(x) for x in warp], "views": views}


def run_opencv(args, globs):
    import cv2

    size = (args.width_n, args.height_n)
    obj = np.zeros((args.width_n * args.height_n, 3), np.float32)
    obj[:, :2] = np.mgrid[0:args.width_n, 0:args.height_n].T.reshape(-1, 2) * args.spacing
    files = [sorted(glob.glob(g)) for g in globs]
    def number(f):
        return int(re.findall(r"\d+", os.path.basename(f))[-1])
    found = []
    for cam in files:
        per = {}
        for f in cam:
            g = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
            ok, c = cv2.findChessboardCorners(g, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not ok:
                continue
            cv2.cornerSubPix(g, c, (11, 11), (-1, -1),
                             (cv2.TERM_CRITERIA_MAX_ITER + cv2.TERM_CRITERIA_EPS, 30, 0.01))
            per[number(f)] = c
        found.append(per)
        image_size = g.shape[::-1]
    cams = []
    Ks, Ds = [], []
    for per in found:
        keys = sorted(per)
        rms, K, D, _, _ = cv2.calibrateCamera([obj] * len(keys), [per[k] for k in keys], image_size, None, None)
        Ks.append(K)
        Ds.append(D)
        cams.append({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "rms_px": rms, "views": len(keys),
                     "distortion": [float(x) for x in D.ravel()]})
    shared = sorted(set(found[0]) & set(found[1]))
    rms, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
        [obj] * len(shared), [found[0][k] for k in shared], [found[1][k] for k in shared], Ks[0], Ds[0], Ks[1],
        Ds[1], image_size, flags=cv2.CALIB_FIX_INTRINSIC)
    return {"cameras": cams, "baseline": float(np.linalg.norm(T)), "rms_px": rms, "views": len(shared)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corners", required=True, help="mrcal corners cache (handrig-calibrate --corners-out)")
    ap.add_argument("--spacing", type=float, required=True, help="square size")
    ap.add_argument("--width-n", type=int, required=True, help="inner corners per row")
    ap.add_argument("--height-n", type=int, required=True, help="inner corners per column")
    ap.add_argument("--focal", type=float, default=500, help="mrcal's initial focal length (px)")
    ap.add_argument("--lensmodel", default="LENSMODEL_OPENCV5")
    ap.add_argument("--outdir", required=True)
    ap.add_argument("--no-warp", action="store_true", help="mrcal without the board warp")
    ap.add_argument("--skip-opencv", action="store_true")
    ap.add_argument("globs", nargs=2, help="one glob of image files per camera")
    args = ap.parse_args()
    out = {"mrcal": run_mrcal(args, args.globs)}
    if not args.skip_opencv:
        out["opencv"] = run_opencv(args, args.globs)
    json.dump(out, sys.stdout, indent=1, default=float)
    print()


if __name__ == "__main__":
    main()
