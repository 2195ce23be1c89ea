import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot as plt, sys
from common import *
d = np.load(f'results/pool_{sys.argv[1]}.npz'); L = int(d['L'])
fig, ax = plt.subplots(3, 1, figsize=(14, 10))
t = np.arange(1024)
ax[0].plot(t, yEst, 'k'); ax[0].plot(t[L:], np.clip(d['runs_cont'][:6].T, 0, 12), lw=.6); ax[0].axvline(768); ax[0].set_title('75% models, continuing free run over the estimation record')
ax[1].plot(t, yVal, 'k'); ax[1].plot(t[L:], np.clip(d['runs_te75'][:6].T, 0, 12), lw=.6); ax[1].set_title('75% models on test')
ax[2].plot(t, yVal, 'k'); ax[2].plot(t[L:], np.clip(d['runs_te100'][:6].T, 0, 12), lw=.6); ax[2].set_title('100% models on test')
plt.tight_layout(); plt.savefig(f'results/plot2_{sys.argv[1]}.png', dpi=65)
print(np.round(d['cont'][:6], 3), np.round(d['te75'][:6], 3), np.round(d['te100'][:6], 3))
