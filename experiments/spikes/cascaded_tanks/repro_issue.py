"""The issue's searched setting (lags 5/5, hidden 5, standardised, refine over the whole record)."""
import time
from common import *
for structure in ('paper', 'linear+tansig'):
    for ep in (100, 300, 1000):
        res, runs, tt = [], [], []
        for s in range(5):
            t = time.time()
            m = NarxModel.fit(uEst, yEst, input_lags=5, output_lags=5, hidden=5, normalization='standard', seed=s, structure=structure)
            try:
                m2 = m.refine(uEst, yEst, horizon=len(uEst) - 5, max_epochs=ep)
                p = free_run(m2, uVal, yVal); runs.append(p); res.append(rmse(p, yVal[5:]))
            except Exception as e:
                print('  seed', s, repr(e)); res.append(np.nan)
            tt.append(time.time() - t)
        ens = rmse(np.mean(runs, 0), yVal[5:]) if runs else np.nan
        print(structure, ep, np.round(res, 3), 'median', round(np.nanmedian(res), 3), 'ens', round(ens, 3), f'{np.mean(tt):.2f}s/member', flush=True)
