"""Grid over lags / hidden / schedule, members trained on the first 75 % with early stopping on
the free-run RMSE (clipped) of the last 25 %. Test numbers only reported."""
import itertools, json, sys
from engine import *
(ut, yt), (uh, yh), c = split(uEst, yEst)
CLIP = clip_bounds(yEst[:c])
sc = Scorer(uEst, yEst, c, 'ho', clip=CLIP)
SCHED = {'full': ((0,), (200,)), '50-full': ((50, 0), (30, 200)), '10-50-200-full': ((10, 50, 200, 0), (20, 20, 20, 200))}
rows = []
for lags, hidden, sk in itertools.product([(2, 2), (3, 3), (5, 5)], [2, 5], SCHED):
    st, se = SCHED[sk]
    ho, te, ho_runs, te_runs, tt = [], [], [], [], []
    for seed in range(5):
        r = member(ut, yt, lags=lags, hidden=hidden, seed=seed, stages=st, stage_epochs=se, scorer=sc, patience=4)
        m = r['model']; L = m.max_lag
        ho.append(r['score']); te.append(fr_rmse(m, uVal, yVal, CLIP)); tt.append(r['times']['total'])
        ho_runs.append(free_run(m, uh, yh, CLIP)); te_runs.append(free_run(m, uVal, yVal, CLIP))
    ens_ho = rmse(np.mean(ho_runs, 0), yh[L:]); ens_te = rmse(np.mean(te_runs, 0), yVal[L:])
    row = dict(lags=lags, hidden=hidden, sched=sk, ho_med=np.median(ho), ho_ens=ens_ho, te_med=np.median(te),
               te_min=min(te), te_max=max(te), te_ens=ens_te, t_member=np.mean(tt))
    rows.append(row)
    print(f"{str(lags):7s} h{hidden} {sk:15s} ho med {row['ho_med']:.3f} ens {ens_ho:.3f} | test med {row['te_med']:.3f} "
          f"[{row['te_min']:.3f},{row['te_max']:.3f}] ens {ens_te:.3f} | {row['t_member']:.2f}s/member", flush=True)
json.dump(rows, open('results/explore2.json', 'w'), default=float, indent=1)
