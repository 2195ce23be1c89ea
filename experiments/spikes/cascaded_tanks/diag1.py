"""Diagnostics: variance vs bias (ensembles of 20), where in time the test error sits."""
from engine import *
(ut, yt), (uh, yh), c = split(uEst, yEst)
CLIP = clip_bounds(yEst[:c])
sc = Scorer(uEst, yEst, c, 'ho', clip=CLIP)
for lags, hidden, st, se in [((3, 3), 5, (10, 50, 200, 0), (20, 20, 20, 200)), ((5, 5), 5, (10, 50, 200, 0), (20, 20, 20, 200)),
                             ((2, 2), 2, (10, 50, 200, 0), (20, 20, 20, 200))]:
    runs, hos, tes = [], [], []
    for seed in range(20):
        r = member(ut, yt, lags=lags, hidden=hidden, seed=seed, stages=st, stage_epochs=se, scorer=sc, patience=4)
        m = r['model']; L = m.max_lag
        p = free_run(m, uVal, yVal, CLIP); runs.append(p); hos.append(r['score']); tes.append(rmse(p, yVal[L:]))
    runs = np.array(runs); hos = np.array(hos); tes = np.array(tes)
    o = np.argsort(hos)
    ens = [rmse(runs[:k].mean(0), yVal[L:]) for k in (1, 3, 5, 10, 20)]
    ens_sel = [rmse(runs[o[:k]].mean(0), yVal[L:]) for k in (1, 3, 5, 10)]
    e = runs.mean(0) - yVal[L:]
    print(lags, hidden, 'test med', np.median(tes).round(3), 'ens first k', np.round(ens, 3), 'ens best-k by ho', np.round(ens_sel, 3),
          'corr(ho,test)', np.corrcoef(hos[np.isfinite(hos)], tes[np.isfinite(hos)])[0, 1].round(2))
    print('   ens20 rmse over [0,50) ', rmse(e[:50], 0), '[50,:)', rmse(e[50:], 0), 'median abs err per 128-block',
          [round(rmse(e[i:i + 128], 0), 2) for i in range(0, len(e), 128)])
