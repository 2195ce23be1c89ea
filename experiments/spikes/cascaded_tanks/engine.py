"""A member: fit (series-parallel) + refine on the free-run error, with early stopping on a
hold-out stretch evaluated by our own free run (refine's own validation is switched off:
validation_fraction=0), in chunks of epochs carrying mu over."""
import time
from common import *


def split(u, y, frac=0.25):
    n = len(u); c = int(round(n * (1 - frac)))
    return (u[:c], y[:c]), (u[c:], y[c:]), c


class Scorer:
    """Hold-out scores of a model trained on the first c samples of (u, y).
    'ho': free run on the hold-out stretch from its first L measured samples;
    'cont': free run from the record's start, scored on the hold-out samples only."""
    def __init__(self, u, y, c, kind='ho', clip=None):
        self.u, self.y, self.c, self.kind, self.clip = u, y, c, kind, clip

    def __call__(self, m):
        L = m.max_lag
        if self.kind == 'ho':
            return fr_rmse(m, self.u[self.c:], self.y[self.c:], self.clip)
        p = free_run(m, self.u, self.y, self.clip)
        if not np.all(np.isfinite(p)):
            return float('inf')
        return rmse(p[self.c - L:], self.y[self.c:])


def member(u, y, *, lags=(5, 5), hidden=5, seed=0, structure='linear+tansig', fit_norm='standard',
           sp_epochs=0, division='none', stages=(10, 50, 200, 0), stage_epochs=(20, 20, 20, 200), chunk=5,
           patience=4, scorer=None, stride_frac=1.0, refine_norm='standard', track=None, increment=False,
           select_all_stages=True):
    """Train one member on (u, y). stages: horizons (0 = full length of the record); each stage runs
    up to stage_epochs epochs in chunks of `chunk` (mu carried over), scored by `scorer` after each
    chunk; a stage stops after `patience` chunks without a new best score (when scorer is given).
    Returns dict(model=best model, score, epochs, trace, times)."""
    times = {'fit': 0.0, 'refine': 0.0, 'score': 0.0}
    t0 = time.perf_counter()
    m = NarxModel.fit(u, y, input_lags=lags[0], output_lags=lags[1], hidden=hidden, seed=seed,
                      structure=structure, normalization=fit_norm, division=division, max_epochs=sp_epochs,
                      increment=increment)
    times['fit'] += time.perf_counter() - t0
    L = m.max_lag
    trace = []

    def score(mm):
        if scorer is None:
            return float('nan')
        t = time.perf_counter(); s = scorer(mm); times['score'] += time.perf_counter() - t
        return s

    best = (score(m), m, 0)
    s0 = best[0]
    trace.append((0, 0, s0, None if track is None else track(m)))
    ep_total = 0
    for H, E in zip(stages, stage_epochs):
        H = len(u) - L if H == 0 else min(H, len(u) - L)
        stride = max(1, int(round(H * stride_frac)))
        mu = 1e-3
        since = 0
        stage_best = (float('inf'), None)
        done = 0
        while done < E:
            n = min(chunk, E - done)
            t = time.perf_counter()
            try:
                m2 = m.refine(u, y, horizon=H, stride=stride, validation_fraction=0.0, normalization=refine_norm,
                              max_epochs=n, mu=mu)
            except ValueError as e:
                times['refine'] += time.perf_counter() - t
                trace.append((H, ep_total, float('nan'), repr(e)))
                break
            times['refine'] += time.perf_counter() - t
            ran = len(m2.history.get('epoch', [])) - 1 if 'epoch' in m2.history else n
            done += n; ep_total += n
            hist_mu = m2.history.get('mu')
            if hist_mu is not None and len(hist_mu):
                mu = float(hist_mu[-1])
            m = m2
            s = score(m)
            trace.append((H, ep_total, s, None if track is None else track(m)))
            if s < best[0] and (select_all_stages or H == stages[-1]):
                best = (s, m, ep_total)
            if s < stage_best[0]:
                stage_best = (s, m); since = 0
            else:
                since += 1
            if m.stop_reason in ('min_grad', 'mu_max'):
                break
            if scorer is not None and patience and since >= patience:
                break
        if scorer is not None and stage_best[1] is not None:
            m = stage_best[1]   # continue the curriculum from the stage's best model
    if scorer is None:
        best = (float('nan'), m, ep_total)
    times['total'] = time.perf_counter() - t0
    return dict(model=best[1], score=best[0], epochs=best[2], trace=trace, times=times, last=m, start_score=s0)
