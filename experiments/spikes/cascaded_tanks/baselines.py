"""Reproduce the issue's baselines (test-record numbers only, for reference)."""
import time
from common import *

out = []
r = [fr_rmse(NarxModel.fit(uEst, yEst, seed=s), uVal, yVal) for s in range(5)]
print("narxnet defaults seeds0-4", np.round(r, 3), "median", np.median(r))
for div in ("random", "none", "block"):
    for lag in (1, 2, 3, 5, 8):
        m = NarxModel.fit(uEst, yEst, structure='linear+tansig', hidden=0, input_lags=lag, output_lags=lag, division=div)
        print("ARX", div, lag, round(fr_rmse(m, uVal, yVal), 3))
# searched setting: lags 5/5 hidden 5 standardised, refine over whole record
res = []
for s in range(5):
    t = time.time()
    m = NarxModel.fit(uEst, yEst, input_lags=5, output_lags=5, hidden=5, normalization='standard', seed=s)
    a = fr_rmse(m, uVal, yVal)
    try:
        m2 = m.refine(uEst, yEst, horizon=len(uEst) - 5)
        b = fr_rmse(m2, uVal, yVal)
        info = (m2.stop_reason, m2.best_epoch, m2.provenance['refinement']['windows'])
    except Exception as e:
        b = float('nan'); info = repr(e)
    res.append(b)
    print("searched seed", s, "sp", round(a, 3), "refined", round(b, 3), info, f"{time.time()-t:.1f}s")
print("median", np.nanmedian(res))
