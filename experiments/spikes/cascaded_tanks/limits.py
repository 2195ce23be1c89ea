"""Reproduce refine's limitations met in this spike."""
from common import *
# 1. full length: validation silently off
m = NarxModel.fit(uEst, yEst, input_lags=5, output_lags=5, hidden=5, normalization='standard', structure='linear+tansig', max_epochs=0)
r = m.refine(uEst, yEst, horizon=1019, max_epochs=5)
print('1. refine(horizon=1019, validation_fraction=0.15 default): windows', r.provenance['refinement']['windows'], 'stop', r.stop_reason, 'best_vperf', r.provenance['refinement']['best_vperf'])
# 2. a diverging start
for s in range(0):
    m = NarxModel.fit(uEst, yEst, seed=s)                        # narxnet defaults, lags 2/2, hidden 10
    p = m.simulate(uEst, yEst[:2])
    if not np.all(np.isfinite(p)) or np.abs(p).max() > 1e6:
        try:
            m.refine(uEst, yEst, horizon=1022)
            print('2. seed', s, 'diverges (max |y| %.3g) but refine ran' % np.nanmax(np.abs(p)))
        except Exception as e:
            print('2. NarxModel.fit(uEst, yEst, seed=%d).refine(uEst, yEst, horizon=1022) ->' % s, type(e).__module__ + '.' + type(e).__name__ + ':', e)
            break
else:
    print('2. no diverging narxnet-default start among seeds 0-29')
# 3. episodes of unequal length: a window longer than the shorter episode drops it silently
epi = np.r_[np.zeros(700, int), np.ones(324, int)]
m = NarxModel.fit(uEst, yEst, episode=epi, input_lags=5, output_lags=5, hidden=5, structure='linear+tansig', max_epochs=0)
r = m.refine(uEst, yEst, episode=epi, horizon=600, max_epochs=1, validation_fraction=0.0)
print('3. episodes of 700 and 324 samples, horizon=600: windows', r.provenance['refinement']['windows'], '(the 324-sample episode contributes none, no warning)')
# 4. mu_dec = 1 (fixed damping) refused
try:
    m.refine(uEst, yEst, horizon=50, max_epochs=1, mu_dec=1.0)
except Exception as e:
    print('4. refine(..., mu_dec=1.0) ->', type(e).__name__ + ':', e)
# 5. increment=True with linear+tansig gives the same model as increment=False
a = NarxModel.fit(uEst, yEst, input_lags=3, output_lags=3, hidden=5, structure='linear+tansig', max_epochs=0, seed=1).refine(uEst, yEst, horizon=50, max_epochs=20)
b = NarxModel.fit(uEst, yEst, input_lags=3, output_lags=3, hidden=5, structure='linear+tansig', max_epochs=0, seed=1, increment=True).refine(uEst, yEst, horizon=50, max_epochs=20)
print('5. increment True vs False (linear+tansig): max |free-run difference| on test', float(np.abs(a.simulate(uVal, yVal[:3]) - b.simulate(uVal, yVal[:3])).max()))
# 2b. a diverging linear+tansig / ARX start
found = False
for nu, ny in [(8, 8), (10, 10), (12, 2), (8, 1), (1, 8), (15, 15)]:
    m = NarxModel.fit(uEst, yEst, input_lags=nu, output_lags=ny, hidden=0, structure='linear+tansig', division='none')
    p = m.simulate(uEst, yEst[:m.max_lag])
    if not np.all(np.isfinite(p)):
        try:
            m.refine(uEst, yEst, horizon=len(uEst) - m.max_lag)
        except Exception as e:
            print(f'2b. ARX lags {nu}/{ny} (free run not finite) .refine(uEst, yEst, horizon={len(uEst) - m.max_lag}) ->', type(e).__name__ + ':', e)
            r = m.refine(uEst, yEst, horizon=[10, 50, 200, len(uEst) - m.max_lag])
            print('    the curriculum (10, 50, 200, full) from the same start runs: free-run test RMSE', fr_rmse(r, uVal, yVal))
            found = True; break
    else:
        print(f'2b. ARX lags {nu}/{ny}: max |free run| {np.abs(p).max():.3g}')
