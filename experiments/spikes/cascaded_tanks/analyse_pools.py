"""Offline analysis of the pools: hold-out numbers (75 % models) beside test numbers (100 % models)."""
import glob, sys
import numpy as np
from common import yVal, yEst, rmse

def ens(runs, y, idx=None, how='mean'):
    r = np.asarray(runs) if idx is None else np.asarray(runs)[idx]
    r = r[np.all(np.isfinite(r), axis=1)]
    return rmse((np.median if how == 'median' else np.mean)(r, 0), y)

print(f"{'pool':14s} | {'ho med':>6s} {'cont med':>8s} {'ho ens5':>7s} {'ho best1/4':>10s} {'ho ens(b2/4)x5':>14s}| {'te med0-4':>9s} {'min':>5s} {'max':>5s} {'ens0-4':>6s} {'ens0-4med':>9s} | "
      f"{'te med20':>8s} {'best1/4 med':>11s} {'[min,max]':>11s} {'ens best2of4 x5':>15s} {'ens20':>5s} {'ens b10/20':>10s}")
for f in sorted(glob.glob('results/pool_*.npz')):
    d = np.load(f); L = int(d['L']); name = f[13:-4]
    yh, yv = yEst[768 + L:], yVal[L:]
    n = len(d['te100'])
    groups = [list(range(4 * s, 4 * s + 4)) for s in range(n // 4)]
    # hold-out side (75 % models): the same rules evaluated on the hold-out
    ho = d['ho']; tr75 = d['tr75']
    ho_best1 = [ho[g[int(np.argmin(tr75[g]))]] for g in groups]
    ho_ens_b2 = [ens(d['runs_ho'], yh, [g[i] for i in np.argsort(tr75[g])[:2]]) for g in groups]
    ho_ens_b2all = ens(d['runs_ho'], yh, np.concatenate([[g[i] for i in np.argsort(tr75[g])[:2]] for g in groups]))
    # test side (100 % models)
    te = d['te100']; tr = d['tr100']
    best1 = [te[g[int(np.argmin(tr[g]))]] for g in groups]
    b2 = np.concatenate([[g[i] for i in np.argsort(tr[g])[:2]] for g in groups])
    o = np.argsort(tr)
    print(f"{name:14s} | {np.median(ho[:5]):6.3f} {np.median(d['cont'][:5]):8.3f} {ens(d['runs_ho'], yh, range(5)):7.3f} {np.median(ho_best1):10.3f} {ho_ens_b2all:14.3f}| "
          f"{np.median(te[:5]):9.3f} {te[:5].min():5.3f} {te[:5].max():5.3f} {ens(d['runs_te100'], yv, range(5)):6.3f} {ens(d['runs_te100'], yv, range(5), 'median'):9.3f} | "
          f"{np.median(te):8.3f} {np.median(best1):11.3f} [{min(best1):.2f},{max(best1):.2f}] {ens(d['runs_te100'], yv, b2):15.3f} {ens(d['runs_te100'], yv):5.3f} {ens(d['runs_te100'], yv, o[:10]):10.3f}")
