"""Hold-out side of a pool with the hold-out in the middle: estimation samples [a, a+256) held out,
training on the two other stretches as episodes. Usage: python pool2.py NAME nu ny hidden sched ep a [n]"""
import sys, time
from common import *
name, nu, ny, hidden, sched, ep, a = sys.argv[1], *map(int, sys.argv[2:5]), sys.argv[5], int(sys.argv[6]), int(sys.argv[7])
n_seeds = int(sys.argv[8]) if len(sys.argv) > 8 else 20
b = a + 256
if sched == 'full':
    STAGES = [(0, 0)]
elif sched == 'cur':
    STAGES = [(10, 20), (50, 20), (200, 20), (0, 0)]
else:
    STAGES = [tuple(map(int, p.split(':'))) for p in sched.split(',')]
keep = np.r_[0:a, b:1024]
u, y = uEst[keep], yEst[keep]
episode = np.r_[np.zeros(a, int), np.ones(1024 - b, int)]
lens = [n for n in (a, 1024 - b) if n > 0]
CL = clip_bounds(y)


def train(seed):
    m = NarxModel.fit(u, y, episode=episode, input_lags=nu, output_lags=ny, hidden=hidden, normalization='standard', seed=seed,
                      structure='linear+tansig', max_epochs=0)
    L = m.max_lag
    for h, e in STAGES:
        h = min(lens) - L if h == 0 else min(h, min(lens) - L)
        e = ep if e == 0 else e
        m = m.refine(u, y, episode=episode, horizon=h, max_epochs=e, validation_fraction=0.0)
    return m


out = {k: [] for k in ('tr', 'ho', 'cont', 'runs_ho', 'runs_cont', 't')}
for s in range(n_seeds):
    t = time.perf_counter()
    m = train(s); L = m.max_lag
    out['t'].append(time.perf_counter() - t)
    out['tr'].append(np.sqrt(np.mean([fr_rmse(m, u[episode == e], y[episode == e], CL) ** 2 for e in range(2) if np.sum(episode == e) > L])))
    ph = free_run(m, uEst[a:b], yEst[a:b], CL); out['runs_ho'].append(ph); out['ho'].append(rmse(ph, yEst[a + L:b]))
    pc = free_run(m, uEst[:b], yEst[:b], CL); out['runs_cont'].append(pc); out['cont'].append(rmse(pc[a - L:], yEst[a:b]))
np.savez(f'results/pool2_{name}_a{a}.npz', L=L, a=a, **{k: np.array(v) for k, v in out.items()})
print(name, a, 't %.2f' % np.mean(out['t']), 'ho med %.3f cont med %.3f tr med %.3f' % (np.median(out['ho']), np.median(out['cont']), np.median(out['tr'])), flush=True)
