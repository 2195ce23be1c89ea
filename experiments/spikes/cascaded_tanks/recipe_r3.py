"""R3: mixed-capacity ensemble, median-combined (the rule the hold-outs supported at design time:
median > mean, mixed > single lags-5/5 configuration, curriculum > full length only). Timed end to end
per recipe seed; members on the whole estimation record."""
import json, time
from common import *
from recipe import train
CONFIGS = [(5, 3, 3), (4, 4, 5), (5, 5, 5), (6, 6, 5)]
PER = 5
res = []
for seed in range(5):
    t0 = time.perf_counter(); clip = clip_bounds(yEst); members = []; tm = []
    for cfg in CONFIGS:
        for i in range(PER):
            t = time.perf_counter(); members.append(train(uEst, yEst, None, cfg, 1000 * seed + i)); tm.append(time.perf_counter() - t)
    t_train = time.perf_counter() - t0
    t = time.perf_counter()
    Lmax = max(m.max_lag for m in members)
    runs = [free_run(m, uVal, yVal, clip)[Lmax - m.max_lag:] for m in members]   # the ensemble starts from Lmax samples
    t_sim = time.perf_counter() - t
    te = [rmse(r, yVal[Lmax:]) for r in runs]
    ens_md = rmse(np.median(runs, 0), yVal[Lmax:]); ens_mean = rmse(np.mean(runs, 0), yVal[Lmax:])
    # the in-sample (estimation record) free run of the ensemble, for the record
    est = [free_run(m, uEst, yEst, clip)[Lmax - m.max_lag:] for m in members]
    r = dict(seed=seed, test_members=te, test_ens_median=ens_md, test_ens_mean=ens_mean, est_ens_median=rmse(np.median(est, 0), yEst[Lmax:]),
             single_first_of_each_cfg=[te[k * PER] for k in range(len(CONFIGS))], t_train=t_train, t_member_mean=float(np.mean(tm)),
             t_member_by_cfg=[float(np.mean(tm[k * PER:(k + 1) * PER])) for k in range(len(CONFIGS))], t_sim_test=t_sim, t_total=time.perf_counter() - t0)
    res.append(r)
    print(f"seed {seed}: ensemble(20, median) {ens_md:.3f} (mean {ens_mean:.3f}); members median {np.median(te):.3f} [{min(te):.3f},{max(te):.3f}]; "
          f"the (5,5,5) member i=0 {te[2 * PER]:.3f}; wall {r['t_total']:.1f} s (train {t_train:.1f}, per-member by cfg {np.round(r['t_member_by_cfg'], 2)})", flush=True)
print('ensemble per seed', np.round([r['test_ens_median'] for r in res], 3), 'median', round(float(np.median([r['test_ens_median'] for r in res])), 3))
print('5,5,5 single member (i=0) per seed', np.round([r['test_members'][2 * PER] for r in res], 3))
json.dump(res, open('results/recipe_R3.json', 'w'), default=float, indent=1)
