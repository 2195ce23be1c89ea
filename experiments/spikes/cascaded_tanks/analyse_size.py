"""Ensemble size by measurement: mixed4 median-combined with k members per configuration (4 configs),
on both hold-outs and (reported only) the test; k-member groups are disjoint seed ranges."""
import numpy as np
from common import yVal, yEst, rmse
names = ['l53h3cur300', 'l44h5cur300', 'l55h5cur300', 'l66h5cur300']
D = {n: (np.load(f'results/pool_{n}.npz'), np.load(f'results/pool2_{n}_a384.npz')) for n in names}
def comb(key, src, idx):
    r = []
    for n in names:
        d = D[n][src]; L = int(d['L']); r += [x[6 - L:] for x in d[key][idx]]
    r = np.asarray(r); r = r[np.all(np.isfinite(r), 1)]; return np.median(r, 0)
for k in (1, 2, 3, 5, 10):
    groups = [list(range(g * k, g * k + k)) for g in range(20 // k)]
    he = [rmse(comb('runs_ho', 0, g), yEst[774:]) for g in groups]
    hm = [rmse(comb('runs_ho', 1, g), yEst[390:640]) for g in groups]
    te = [rmse(comb('runs_te100', 0, g), yVal[6:]) for g in groups]
    print(f'{4 * k:2d} members ({len(groups)} groups): hold-out end med {np.median(he):.3f} mid med {np.median(hm):.3f} | test med {np.median(te):.3f} [{min(te):.3f}, {max(te):.3f}]')
