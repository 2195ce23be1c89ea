"""A :class:`Dataset` to and from Minari, the offline-RL dataset format (``pip install minari``).

Each episode of the Dataset becomes one Minari episode of ``ServoPendulum-v0`` transitions:

- ``observations`` (n + 1, 4) [m, m/s, rad, rad/s]: the recorded states, and for an episode that
  fell the state the fall ended in (``metadata["falls"]``, the true state), so the terminating
  transition is there;
- ``actions`` (n, 1): the voltages applied [V] (after the amplifier's saturation);
- ``rewards``: by the env's own rules (``_native.EnvConfig.outcomes``) for the ``reward`` mode
  asked for (``"alive"`` or ``"quadratic"``) and the Dataset's limits;
- ``terminations``: True on a fall's last step; ``truncations``: True on the last step of an
  episode that did not fall (the collection's duration ended it);
- ``infos``: ``time`` [s], ``voltage`` [V] and ``excitation`` [V] per observation, so the
  Dataset comes back whole (an episode that did not fall keeps its last voltage there).

The Dataset's metadata (preset, gain, excitation, sensor, ...) goes into the Minari dataset's
metadata as JSON (``servo_pendulum_metadata``), with the reward mode. A sample of n rows gives n - 1
transitions when the episode did not fall (the state after its last voltage was not recorded)
and n when it fell.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError, DataError

from .dataset import Dataset

#: The Minari metadata key that holds the Dataset's metadata (JSON).
METADATA_KEY = "servo_pendulum_metadata"
ENV_ID = "ServoPendulum-v0"


def _minari() -> Any:
    import importlib

    try:  # an optional dependency, without type information: imported by name
        return importlib.import_module("minari")
    except ImportError as e:
        raise ConfigError('Minari conversion needs the minari package: pip install "minari[hdf5]"', "minari") from e


def to_minari(
    data: Dataset,
    dataset_id: str,
    *,
    reward: str = "alive",
    author: str | None = None,
    description: str | None = None,
) -> Any:
    """Write ``data`` as the local Minari dataset ``dataset_id`` (e.g. ``"servo-pendulum/lsvf-v0"``)
    and return it (a ``minari.MinariDataset``). ``reward``: the env's reward mode to label the
    transitions with. Needs a Dataset with 4 state outputs and one voltage input."""
    minari = _minari()
    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401  (registers ServoPendulum-v0, whose spec Minari records)

    if data.u.shape[1] != 1 or data.y.shape[1] != 4:
        raise DataError(
            f"a Minari dataset of ServoPendulum-v0 needs 1 input and 4 outputs, got {data.u.shape[1]} and "
            f"{data.y.shape[1]}",
            "y",
        )
    if reward not in ("alive", "quadratic"):
        raise ConfigError(f'reward must be "alive" or "quadratic", got {reward!r}', "reward")
    md = data.metadata
    rules = _native.EnvConfig(
        dt=float(data.dt),
        max_voltage=float(md.get("max_voltage", np.inf)),
        x_limit=float(md.get("x_limit", np.inf)),
        theta_limit=float(md.get("theta_limit", np.inf)),
        reward=reward,
    )
    falls = {int(f["episode"]): np.asarray(f["state"], dtype=np.float64) for f in md.get("falls", [])}
    w = data.w if data.w is not None else np.full_like(data.u, np.nan)
    episode, times = np.asarray(data.episode), np.asarray(data.t)
    buffers = []
    for e in np.unique(episode):
        rows = np.flatnonzero(episode == e)
        y, u, t, we = data.y[rows], data.u[rows, 0], times[rows], w[rows, 0]
        fell = int(e) in falls
        obs = np.vstack([y, falls[int(e)][None]]) if fell else y
        actions = u if fell else u[:-1]
        n = len(actions)
        rewards, terminated = _native.EnvConfig.outcomes(
            rules, [(tuple(obs[k + 1]), float(actions[k])) for k in range(n)]
        )
        terminations = np.zeros(n, bool)
        truncations = np.zeros(n, bool)
        if n:
            terminations[-1], truncations[-1] = fell, not fell
        pad = [np.nan] if fell else []  # a fallen episode's final observation has no voltage after it
        buffers.append(
            minari.data_collector.EpisodeBuffer(
                id=int(e),
                observations=obs,
                actions=actions[:, None],
                rewards=list(rewards),
                terminations=list(terminations),
                truncations=list(truncations),
                infos={
                    "time": np.append(t, t[-1] + data.dt) if fell else t,
                    "voltage": np.append(u, pad),
                    "excitation": np.append(we, pad),
                },
            )
        )
    space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float64)
    max_v = float(md.get("max_voltage", np.inf))
    action_space = gym.spaces.Box(-max_v, max_v, (1,), np.float64)
    out = minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=ENV_ID,
        observation_space=space,
        action_space=action_space,
        author=author,
        description=description or f"servo-pendulum closed-loop data ({md.get('preset', 'unknown')} preset)",
        algorithm_name=str(md.get("source", "servo-pendulum collect")),
    )
    out.storage.update_metadata(
        {METADATA_KEY: json.dumps({"metadata": md, "dt": float(data.dt), "reward": reward}, default=float)}
    )
    return out


def from_minari(source: Any) -> Dataset:
    """The Dataset a :func:`to_minari` dataset came from (``source``: its id or the
    ``minari.MinariDataset``), exact to the bit; a Minari dataset of this env written by other
    tools (without the metadata or infos) gives its observations as ``y`` and actions as ``u``."""
    minari = _minari()
    ds = minari.load_dataset(source) if isinstance(source, str) else source
    raw = ds.storage.metadata.get(METADATA_KEY)
    info = json.loads(raw) if raw else {}
    md = dict(info.get("metadata", {}))
    dt = info.get("dt")
    us, ys, ts, ws, eps = [], [], [], [], []
    for i, ep in enumerate(ds.iterate_episodes()):
        obs = np.asarray(ep.observations, dtype=np.float64)
        infos = ep.infos or {}
        fell = bool(np.asarray(ep.terminations)[-1]) if len(ep.terminations) else False
        keep = len(obs) - 1 if fell else len(obs)  # a fall's final state is the metadata's, not a sample
        if "voltage" in infos:
            u = np.asarray(infos["voltage"], dtype=np.float64)[:keep]
        else:
            u = np.append(np.asarray(ep.actions, dtype=np.float64).reshape(-1), np.nan)[:keep]
        ys.append(obs[:keep])
        us.append(u[:, None])
        if "time" in infos:
            ts.append(np.asarray(infos["time"], dtype=np.float64)[:keep])
        if "excitation" in infos:
            ws.append(np.asarray(infos["excitation"], dtype=np.float64)[:keep, None])
        eps.append(np.full(keep, i, dtype=np.int64))
    if dt is None:
        raise DataError("this Minari dataset records no sample period; it was not written by to_minari", "dt")
    u, y = np.vstack(us), np.vstack(ys)
    w = np.vstack(ws) if len(ws) == len(us) and not np.all(np.isnan(np.vstack(ws))) else None
    t = np.concatenate(ts) if len(ts) == len(us) else None
    return Dataset(u, y, float(dt), episode=np.concatenate(eps), t=t, w=w, metadata=md)
