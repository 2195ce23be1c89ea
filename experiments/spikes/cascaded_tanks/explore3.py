"""Structural variants (input lags, increment, paper structure), members on the first 75 %
early-stopped on the last 25 %; schedule 10-50-200-full."""
import itertools, json, sys
from engine import *
(ut, yt), (uh, yh), c = split(uEst, yEst)
CLIP = clip_bounds(yEst[:c])
sc = Scorer(uEst, yEst, c, 'ho', clip=CLIP)
variants = []
for nu, ny, h in [(5, 2, 3), (8, 2, 3), (12, 2, 3), (5, 3, 3), (8, 3, 3), (12, 3, 3), (8, 3, 6), (4, 4, 3), (8, 4, 3)]:
    variants.append(dict(lags=(nu, ny), hidden=h))
variants += [dict(lags=(3, 3), hidden=5, increment=True), dict(lags=(5, 5), hidden=5, increment=True),
             dict(lags=(3, 3), hidden=5, structure='paper'), dict(lags=(3, 3), hidden=0), dict(lags=(8, 3), hidden=0)]
rows = []
for v in variants:
    ho, te, ho_runs, te_runs, tt = [], [], [], [], []
    for seed in range(5):
        r = member(ut, yt, seed=seed, stages=(10, 50, 200, 0), stage_epochs=(20, 20, 20, 200), scorer=sc, patience=4, **v)
        m = r['model']; L = m.max_lag
        ho.append(r['score']); te.append(fr_rmse(m, uVal, yVal, CLIP)); tt.append(r['times']['total'])
        ho_runs.append(free_run(m, uh, yh, CLIP)); te_runs.append(free_run(m, uVal, yVal, CLIP))
    ens_ho = rmse(np.mean(ho_runs, 0), yh[L:]); ens_te = rmse(np.mean(te_runs, 0), yVal[L:])
    row = dict(v=str(v), ho_med=np.median(ho), ho_ens=ens_ho, te_med=np.median(te), te_min=min(te), te_max=max(te), te_ens=ens_te, t=np.mean(tt))
    rows.append(row)
    print(f"{str(v):55s} ho med {row['ho_med']:.3f} ens {ens_ho:.3f} | test med {row['te_med']:.3f} "
          f"[{row['te_min']:.3f},{row['te_max']:.3f}] ens {ens_te:.3f} | {row['t']:.2f}s", flush=True)
json.dump(rows, open('results/explore3.json', 'w'), default=float, indent=1)
