"""Members trained on the whole estimation record: does the in-sample free-run RMSE predict the test one?"""
import time
from common import *
CLIP = clip_bounds(yEst)
for lags, hidden, ep in [((5, 5), 5, 300), ((3, 3), 5, 300), ((5, 3), 3, 300)]:
    tr, te, runs = [], [], []
    t0 = time.time()
    for s in range(20):
        m = NarxModel.fit(uEst, yEst, input_lags=lags[0], output_lags=lags[1], hidden=hidden, normalization='standard', seed=s,
                          structure='linear+tansig', max_epochs=0)
        L = m.max_lag
        try:
            m = m.refine(uEst, yEst, horizon=len(uEst) - L, max_epochs=ep)
        except Exception as e:
            print(repr(e)); continue
        tr.append(fr_rmse(m, uEst, yEst, CLIP)); p = free_run(m, uVal, yVal, CLIP); runs.append(p); te.append(rmse(p, yVal[L:]))
    tr, te = np.array(tr), np.array(te); o = np.argsort(tr)
    print(lags, hidden, ep, f'{(time.time()-t0)/20:.2f}s/member', 'test med', np.median(te).round(3), 'corr', np.corrcoef(tr, te)[0, 1].round(2),
          'spearman', np.corrcoef(np.argsort(np.argsort(tr)), np.argsort(np.argsort(te)))[0, 1].round(2))
    print('   train fr sorted', np.round(tr[o], 3)); print('   test in that order', np.round(te[o], 3))
    print('   ens20', round(rmse(np.mean(runs, 0), yVal[L:]), 3), 'ens best5 by train', round(rmse(np.mean(np.array(runs)[o[:5]], 0), yVal[L:]), 3))
