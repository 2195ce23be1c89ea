"""Mid hold-out ([384, 640)) numbers per config beside the test numbers of the 100 % pools."""
import glob
import numpy as np
from common import yVal, yEst, rmse

def ens(runs, y, idx, how):
    r = np.asarray(runs)[idx]; r = r[np.all(np.isfinite(r), 1)]
    return rmse((np.median if how == 'median' else np.mean)(r, 0), y)

print(f"{'config':14s} | hold-out: {'med5':>5s} {'med20':>5s} {'ens5':>5s} {'ens5md':>6s} {'b5/20':>5s} {'b5md':>5s} {'cont-ens5':>9s} | test: {'med5':>5s} {'min':>5s} {'max':>5s} {'ens5':>5s} {'ens5md':>6s} {'med20':>5s} {'b5/20':>5s} {'b5md':>5s} {'ens20md':>7s}")
for f in sorted(glob.glob('results/pool2_*_a384.npz')):
    h = np.load(f); name = f[14:-9]; L = int(h['L']); a = int(h['a'])
    d = np.load(f'results/pool_{name}.npz')
    yh = yEst[a + L:a + 256]; yv = yVal[L:]
    oh = np.argsort(h['tr']); ot = np.argsort(d['tr100'])
    r5 = list(range(5))
    print(f"{name:14s} | hold-out: {np.median(h['ho'][:5]):5.3f} {np.median(h['ho']):5.3f} {ens(h['runs_ho'], yh, r5, 'mean'):5.3f} {ens(h['runs_ho'], yh, r5, 'median'):6.3f} "
          f"{ens(h['runs_ho'], yh, oh[:5], 'mean'):5.3f} {ens(h['runs_ho'], yh, oh[:5], 'median'):5.3f} {rmse(np.mean(h['runs_cont'][:5], 0)[a - L:], yEst[a:a + 256]):9.3f} | "
          f"test: {np.median(d['te100'][:5]):5.3f} {d['te100'][:5].min():5.3f} {d['te100'][:5].max():5.3f} {ens(d['runs_te100'], yv, r5, 'mean'):5.3f} {ens(d['runs_te100'], yv, r5, 'median'):6.3f} "
          f"{np.median(d['te100']):5.3f} {ens(d['runs_te100'], yv, ot[:5], 'mean'):5.3f} {ens(d['runs_te100'], yv, ot[:5], 'median'):5.3f} {ens(d['runs_te100'], yv, range(20), 'median'):7.3f}")
