"""Both hold-outs (end: last 25 %, mid: [384, 640)) per config, ensemble-level (median of 10 members'
free runs) and member-level (median RMSE of 20), beside the test numbers."""
import glob
import numpy as np
from common import yVal, yEst, rmse
def ensmd(runs, y, idx):
    r = np.asarray(runs)[list(idx)]; r = r[np.all(np.isfinite(r), 1)]; return rmse(np.median(r, 0), y)
print(f"{'config':14s} | {'end med20':>9s} {'end ens10md':>11s} | {'mid med20':>9s} {'mid ens10md':>11s} | {'score':>6s} | test: {'med0-4':>6s} {'med20':>5s} {'ens10md':>7s} {'ens10md(10-19)':>14s}")
rows = []
for f in sorted(glob.glob('results/pool2_*_a384.npz')):
    h = np.load(f); name = f[14:-9]; L = int(h['L']); d = np.load(f'results/pool_{name}.npz')
    e_med = np.median(d['ho']); e_ens = ensmd(d['runs_ho'], yEst[768 + L:], range(10))
    m_med = np.median(h['ho']); m_ens = ensmd(h['runs_ho'], yEst[384 + L:640], range(10))
    score = np.sqrt((e_ens ** 2 + m_ens ** 2) / 2)
    rows.append((score, name))
    print(f"{name:14s} | {e_med:9.3f} {e_ens:11.3f} | {m_med:9.3f} {m_ens:11.3f} | {score:6.3f} | test: {np.median(d['te100'][:5]):6.3f} {np.median(d['te100']):5.3f} "
          f"{ensmd(d['runs_te100'], yVal[L:], range(10)):7.3f} {ensmd(d['runs_te100'], yVal[L:], range(10, 20)):14.3f}")
print('chosen by the combined hold-out ensemble score:', min(rows))
