"""Where one member's time goes (lags 5/5, hidden 5, curriculum, whole record), threads 2 vs 1."""
import time
from common import *
from recipe import CURRICULUM
for threads in (2, 1):
    tt = {}
    for s in range(5):
        t = time.perf_counter()
        m = NarxModel.fit(uEst, yEst, input_lags=5, output_lags=5, hidden=5, normalization='standard', seed=s, structure='linear+tansig', max_epochs=0, threads=threads)
        tt.setdefault('fit (ARX least squares + NW init)', []).append(time.perf_counter() - t)
        for hz, ep in CURRICULUM:
            hz = len(uEst) - 5 if hz == 0 else hz
            t = time.perf_counter(); m = m.refine(uEst, yEst, horizon=hz, max_epochs=ep, validation_fraction=0.0, threads=threads)
            tt.setdefault(f'refine H={hz} x{ep} (ran {len(m.history["epoch"]) - 1} epochs, stop {m.stop_reason})', []).append(time.perf_counter() - t)
        t = time.perf_counter(); p = m.simulate(uVal, yVal[:5]); tt.setdefault('simulate 1019 steps', []).append(time.perf_counter() - t)
        t = time.perf_counter(); p = sim_clipped_loop(m, uVal, yVal[:5], clip_bounds(yEst)); tt.setdefault('clipped free run (python loop)', []).append(time.perf_counter() - t)
    print('threads', threads)
    for k, v in tt.items():
        print(f'   {k:60s} {np.mean(v) * 1e3:8.1f} ms  (min {np.min(v) * 1e3:.1f}, max {np.max(v) * 1e3:.1f})')
