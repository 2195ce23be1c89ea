"""Implicit regularisation: trainlm with a fixed damping mu (mu_dec = 1) in every refine stage.
Members on the whole record (test), and on the record minus the mid hold-out [384, 640) (hold-out)."""
import sys, time
from common import *
from recipe import CURRICULUM
CL = clip_bounds(yEst)
keep = np.r_[0:384, 640:1024]; epi = np.r_[np.zeros(384, int), np.ones(384, int)]
def train(u, y, episode, seed, mu, mu_dec, cfg=(5, 5, 5)):
    m = NarxModel.fit(u, y, episode=episode, input_lags=cfg[0], output_lags=cfg[1], hidden=cfg[2], normalization='standard', seed=seed, structure='linear+tansig', max_epochs=0)
    lw = (379 if episode is not None else len(u) - m.max_lag)
    for hz, ep in CURRICULUM:
        hz = lw if hz == 0 else min(hz, lw)
        m = m.refine(u, y, episode=episode, horizon=hz, max_epochs=ep, validation_fraction=0.0, mu=mu, mu_dec=mu_dec)
    return m
for mu, mu_dec in [(0.1, 0.999999), (1.0, 0.999999), (10.0, 0.999999)]:
    te, ho, rt, rh = [], [], [], []; t0 = time.time()
    for s in range(10):
        m = train(uEst, yEst, None, s, mu, mu_dec); p = free_run(m, uVal, yVal, CL); rt.append(p); te.append(rmse(p, yVal[5:]))
        m = train(uEst[keep], yEst[keep], epi, s, mu, mu_dec); p = free_run(m, uEst[384:640], yEst[384:640], CL); rh.append(p); ho.append(rmse(p, yEst[389:640]))
    print(f'mu {mu} mu_dec {mu_dec}: mid-ho med {np.median(ho):.3f} ens10md {rmse(np.median(rh, 0), yEst[389:640]):.3f} | test med {np.median(te):.3f} '
          f'[{min(te):.3f},{max(te):.3f}] q75 {np.percentile(te, 75):.3f} ens10md {rmse(np.median(rt, 0), yVal[5:]):.3f} | {(time.time()-t0)/20:.2f}s/member', flush=True)
