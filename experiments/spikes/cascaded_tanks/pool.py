"""Pools of restarts per config, trained (a) on the first 75 % (hold-out = last 25 %) and (b) on the
whole estimation record. Stores in-sample free-run RMSE, hold-out RMSE and test free runs for offline
analysis of selection / ensemble rules. Usage: python pool.py NAME nu ny hidden sched epochs [n_seeds]"""
import sys, time
from common import *
name, nu, ny, hidden, sched, ep = sys.argv[1], *map(int, sys.argv[2:5]), sys.argv[5], int(sys.argv[6])
n_seeds = int(sys.argv[7]) if len(sys.argv) > 7 else 20
c = 768
# sched: 'full', 'cur' (10, 50, 200 x 20 epochs, then full x ep) or an explicit 'H:E,H:E,...' (H=0: full
# length, E=0: ep); a trailing '/s' sets stride = H // s (overlapping windows).
STRIDE_DIV = 1
if '/' in sched:
    sched, sd = sched.split('/'); STRIDE_DIV = int(sd)
if sched == 'full':
    STAGES = [(0, 0)]
elif sched == 'cur':
    STAGES = [(10, 20), (50, 20), (200, 20), (0, 0)]
else:
    STAGES = [tuple(map(int, p.split(':'))) for p in sched.split(',')]


def train(u, y, seed):
    m = NarxModel.fit(u, y, input_lags=nu, output_lags=ny, hidden=hidden, normalization='standard', seed=seed,
                      structure='linear+tansig', max_epochs=0)
    L = m.max_lag
    for h, e in STAGES:
        h = len(u) - L if h == 0 else h
        e = ep if e == 0 else e
        m = m.refine(u, y, horizon=h, max_epochs=e, validation_fraction=0.0, stride=max(1, h // STRIDE_DIV))
    return m


out = {k: [] for k in ('tr75', 'ho', 'cont', 'runs_ho', 'runs_cont', 'te75', 'runs_te75', 'tr100', 'te100', 'runs_te100', 't75', 't100')}
for s in range(n_seeds):
    for part in ('75', '100'):
        u, y = (uEst[:c], yEst[:c]) if part == '75' else (uEst, yEst)
        CL = clip_bounds(y)
        t = time.perf_counter()
        try:
            m = train(u, y, s); L = m.max_lag
            err = None
        except ValueError as e:
            m = None; err = repr(e)
        out['t' + part].append(time.perf_counter() - t)
        if m is None:
            print('seed', s, part, err, flush=True)
            L = max(nu, ny); nanrun = lambda n: np.full(n, np.nan)
            if part == '75':
                out['tr75'].append(np.inf); out['ho'].append(np.inf); out['cont'].append(np.inf)
                out['runs_ho'].append(nanrun(256 - L)); out['runs_cont'].append(nanrun(1024 - L)); out['te75'].append(np.inf); out['runs_te75'].append(nanrun(1024 - L))
            else:
                out['tr100'].append(np.inf); out['te100'].append(np.inf); out['runs_te100'].append(nanrun(1024 - L))
            continue
        pt = free_run(m, uVal, yVal, CL)
        if part == '75':
            out['tr75'].append(fr_rmse(m, u, y, CL))
            ph = free_run(m, uEst[c:], yEst[c:], CL); out['runs_ho'].append(ph); out['ho'].append(rmse(ph, yEst[c + L:]))
            pc = free_run(m, uEst, yEst, CL); out['runs_cont'].append(pc); out['cont'].append(rmse(pc[c - L:], yEst[c:]))
            out['te75'].append(rmse(pt, yVal[L:])); out['runs_te75'].append(pt)
        else:
            out['tr100'].append(fr_rmse(m, u, y, CL)); out['te100'].append(rmse(pt, yVal[L:])); out['runs_te100'].append(pt)
np.savez(f'results/pool_{name}.npz', L=L, **{k: np.array(v) for k, v in out.items()})
print(name, 't75 %.2f t100 %.2f' % (np.mean(out['t75']), np.mean(out['t100'])), 'te100 med %.3f' % np.median(out['te100']), flush=True)
