"""Mixed ensembles: members of several configurations pooled, median- or mean-combined. Groups of
member seeds [5g, 5g+5) stand for recipe seeds g = 0..3. Hold-out numbers from the end and mid pools."""
import numpy as np
from common import yVal, yEst, rmse
def comb(runs, how):
    r = np.asarray(runs); r = r[np.all(np.isfinite(r), 1)]
    return np.median(r, 0) if how == 'median' else np.mean(r, 0)
sets = {'mixed4': ['l53h3cur300', 'l44h5cur300', 'l55h5cur300', 'l66h5cur300'], 'l55h5cur300': ['l55h5cur300'],
        'l53h3cur300': ['l53h3cur300'], 'mixed3(no l53h3)': ['l44h5cur300', 'l55h5cur300', 'l66h5cur300']}
for sname, names in sets.items():
    for how in ('median', 'mean'):
        te, he, hm = [], [], []
        for g in range(4):
            idx = list(range(5 * g, 5 * g + 5))
            rt, re_, rm = [], [], []
            for n in names:
                d = np.load(f'results/pool_{n}.npz'); h = np.load(f'results/pool2_{n}_a384.npz'); L = int(d['L'])
                # align to the largest lag of the set (6): drop leading samples
                cut = 6 - L
                rt += [r[cut:] for r in d['runs_te100'][idx]]; re_ += [r[cut:] for r in d['runs_ho'][idx]]; rm += [r[cut:] for r in h['runs_ho'][idx]]
            te.append(rmse(comb(rt, how), yVal[6:])); he.append(rmse(comb(re_, how), yEst[768 + 6:])); hm.append(rmse(comb(rm, how), yEst[384 + 6:640]))
        print(f'{sname:17s} {how:6s} members {5 * len(names):2d} | hold-out end {np.median(he):.3f} mid {np.median(hm):.3f} | test per group {np.round(te, 3)} median {np.median(te):.3f}')
