import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot as plt
from engine import *
CLIP = clip_bounds(yEst)
runs = []
for seed in range(10):
    r = member(uEst, yEst, lags=(3, 3), hidden=5, seed=seed, stages=(10, 50, 200, 0), stage_epochs=(20, 20, 20, 100), scorer=None)
    runs.append(free_run(r['model'], uVal, yVal, CLIP))
    print(seed, fr_rmse(r['model'], uVal, yVal, CLIP))
runs = np.array(runs)
print('ens', rmse(runs.mean(0), yVal[3:]))
fig, ax = plt.subplots(3, 1, figsize=(14, 9))
t = np.arange(1024)
ax[0].plot(t, yVal, 'k', lw=1); ax[0].plot(t[3:], runs.T, lw=0.5); ax[0].plot(t[3:], runs.mean(0), 'r', lw=1.5)
ax[1].plot(t[3:], runs.mean(0) - yVal[3:], 'r'); ax[1].axhline(0, color='k')
ax[2].plot(t, uVal, 'b'); ax[2].plot(t, uEst, 'g', alpha=.5)
ax[0].plot(t, yEst, 'g', alpha=.3)
plt.savefig('results/plot1.png', dpi=70)
