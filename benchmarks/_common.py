"""Timing and reporting helpers shared by the benchmark scripts (run them from the repository root)."""

from __future__ import annotations

import gc
import os
import platform
import time
from collections.abc import Callable


class gc_off:
    """The collector off inside, as ``timeit`` does, so a collection does not land in one sample."""

    def __enter__(self):
        gc.collect()
        self.was = gc.isenabled()
        gc.disable()

    def __exit__(self, *exc):
        if self.was:
            gc.enable()


def timed(fn: Callable[[], object]) -> tuple[float, object]:
    """Wall time of one call [s] with the collector off, and its result."""
    with gc_off():
        start = time.perf_counter()
        result = fn()
        elapsed = time.perf_counter() - start
    return elapsed, result


def run_env(env, action, n_steps: int) -> int:
    """`n_steps` steps under a fixed action, resetting at every episode end (seed 0 first); returns
    episodes ended. The step loop every env benchmark times."""
    env.reset(seed=0)
    ended = 0
    for _ in range(n_steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            ended += 1
    return ended


def table(headers: list[str], rows: list[list[str]]) -> str:
    """A plain fixed-width table: first column left-aligned, the figures right-aligned."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    return "\n".join([line(headers), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


def cpu_model() -> str:
    """The processor's marketing name (from /proc/cpuinfo where there is one)."""
    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for row in f:
                if row.startswith("model name"):
                    return row.split(":", 1)[1].strip()
    except OSError:
        pass
    return model


def machine_base() -> dict:
    """What every benchmark reports about the machine it ran on."""
    return {
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }


class CpuWatch:
    """CPU taken by other processes (and stolen by the hypervisor) while a section runs."""

    HZ = os.sysconf("SC_CLK_TCK")

    @staticmethod
    def _sample() -> tuple[float, float, float, float]:
        try:
            with open("/proc/stat") as f:
                v = [int(x) for x in f.readline().split()[1:]]
            busy = (v[0] + v[1] + v[2] + v[5] + v[6]) / CpuWatch.HZ
            steal = (v[7] if len(v) > 7 else 0) / CpuWatch.HZ
        except (OSError, ValueError, IndexError):
            busy = steal = float("nan")
        t = os.times()
        return time.perf_counter(), busy, steal, t.user + t.system

    def __enter__(self):
        self.start = self._sample()
        return self

    def __exit__(self, *exc):
        end = self._sample()
        wall = end[0] - self.start[0]
        own = end[3] - self.start[3]
        self.result = {
            "wall_s": wall,
            "own_cores": own / wall,
            "other_cores": max((end[1] - self.start[1]) - own, 0.0) / wall,
            "steal_cores": (end[2] - self.start[2]) / wall,
        }

    def line(self) -> str:
        r = self.result
        return (
            f"   load: this process {r['own_cores']:.2f} cores, other processes {r['other_cores']:.2f} cores, "
            f"steal {r['steal_cores']:.2f} cores on average over {r['wall_s']:.0f} s"
        )
