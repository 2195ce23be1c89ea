"""The variant table of NOTES.md from the pools (results/pool_*.npz, results/pool2_*_a384.npz)."""
import glob, os
import numpy as np
from common import yVal, yEst, rmse
def ensmd(r, y): r = np.asarray(r); r = r[np.all(np.isfinite(r), 1)]; return rmse(np.median(r, 0), y)
def ensmean(r, y): r = np.asarray(r); r = r[np.all(np.isfinite(r), 1)]; return rmse(np.mean(r, 0), y)
print('| variant (linear+tansig, standard, clipped free run) | hold-out end: member med (20) / ens-5 median-comb | hold-out mid: member med (20) / ens-5 | test: member med seeds 0-4 [min, max] | test member med (20 seeds) | test ens seeds 0-4: median-comb / mean | s per member (whole record) |')
print('|---|---|---|---|---|---|---|')
for f in sorted(glob.glob('results/pool_*.npz')):
    d = np.load(f); n = f[13:-4]; L = int(d['L'])
    mid = f'results/pool2_{n}_a384.npz'
    if os.path.exists(mid):
        h = np.load(mid); ms = f"{np.median(h['ho']):.3f} / {ensmd(h['runs_ho'][:5], yEst[384 + L:640]):.3f}"
    else:
        ms = '-'
    te = d['te100'][:5]
    print(f"| {n} | {np.median(d['ho']):.3f} / {ensmd(d['runs_ho'][:5], yEst[768 + L:]):.3f} | {ms} | {np.median(te):.3f} [{te.min():.3f}, {te.max():.3f}] | "
          f"{np.median(d['te100']):.3f} | {ensmd(d['runs_te100'][:5], yVal[L:]):.3f} / {ensmean(d['runs_te100'][:5], yVal[L:]):.3f} | {np.mean(d['t100']):.2f} |")
