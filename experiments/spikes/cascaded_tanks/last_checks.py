"""(1) Member selection by in-sample free-run RMSE (whole estimation record) in the 100 % pools.
(2) Initial condition: y_init raw vs replaced by the mean / a line fit of its L samples."""
import glob
from common import *
def ensmd(r, y): r = np.asarray(r); r = r[np.all(np.isfinite(r), 1)]; return rmse(np.median(r, 0), y)
print('(1) pool: ens10 median-combined, first 10 vs best 10 of 20 by in-sample free-run RMSE')
for f in sorted(glob.glob('results/pool_*.npz')):
    d = np.load(f); L = int(d['L']); o = np.argsort(d['tr100'])
    print(f'  {f[13:-4]:15s} first10 {ensmd(d["runs_te100"][:10], yVal[L:]):.3f}  best10 {ensmd(d["runs_te100"][o[:10]], yVal[L:]):.3f}  all20 {ensmd(d["runs_te100"], yVal[L:]):.3f}')
from recipe import train
CL = clip_bounds(yEst)
print('(2) initial condition (l55h5 curriculum members on the whole record; test and end-of-record free run from 768)')
for s in range(5):
    m = train(uEst, yEst, None, (5, 5, 5), s); L = m.max_lag
    out = []
    for name, f in [('raw', lambda v: v), ('mean', lambda v: np.full(L, v.mean())),
                    ('line', lambda v: np.polyval(np.polyfit(np.arange(L), v, 1), np.arange(L)))]:
        yi = f(yVal[:L].copy()); p = sim_clipped(m, uVal, yi, CL)
        out.append(f'{name} {rmse(p, yVal[L:]):.3f} (first 50: {rmse(p[:50], yVal[L:L + 50]):.3f})')
    print('  seed', s, ' | '.join(out))
