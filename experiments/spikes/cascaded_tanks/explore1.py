"""How does the hold-out score track the test score along a refine curriculum?"""
import sys
from engine import *
(ut, yt), (uh, yh), c = split(uEst, yEst)
test = lambda m: fr_rmse(m, uVal, yVal)
for cfg in [dict(lags=(5, 5), hidden=5), dict(lags=(3, 3), hidden=5), dict(lags=(2, 2), hidden=5)]:
    for kind in ('ho',):
        sc = Scorer(uEst, yEst, c, kind)
        cont = Scorer(uEst, yEst, c, 'cont')
        for seed in range(3):
            r = member(uEst[:c], yEst[:c], seed=seed, scorer=sc, track=lambda m: (round(test(m), 3), round(cont(m), 3)),
                       patience=0, **cfg)
            print(cfg, seed, 'best ho', round(r['score'], 3), 'ep', r['epochs'], 'test', round(test(r['model']), 3),
                  {k: round(v, 2) for k, v in r['times'].items()})
            print('   ', [(h, e, round(s, 3), t) for h, e, s, t in r['trace']][::2])
