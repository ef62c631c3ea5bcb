"""Baseline 3: Numba, a ``prange`` loop over samples, the equations scalar per sample.

The source of ``benchmarks/_equations.py`` is executed a second time with scalar primitives
(``where``, the US76 layer search, the Table 1 interpolation, ``all_finite``) and every model
function is compiled with ``numba.njit(fastmath=False)``; the driver is
``njit(parallel=True, fastmath=False)`` with ``prange`` over samples (``numba.set_num_threads``
threads, 2 on the benchmark machine) and the step loop inside, so one sample's state (20
floats) stays in cache for the whole run.
"""

from __future__ import annotations

import inspect
import math
import time

import numba
import numpy as np
from numba import njit, prange

from benchmarks import _equations as eq
from benchmarks import baselines_numpy

_JIT = dict(fastmath=False, error_model="numpy")
_MODEL_FUNCTIONS = ("clip", "cross", "air_data", "aero_force", "aero_moment",
                    "angular_acceleration", "roll_coupling", "roll_coupling_jacobian_hand", "rhs",
                    "rk4_step", "crossing", "update_running", "post")

_LAYER_BASE, _LAYER_LAPSE = eq.LAYER_BASE, eq.LAYER_LAPSE
_LAYER_T, _LAYER_P = eq.LAYER_T, eq.LAYER_P
_WIND_ALT, _WIND_SPEED = eq.WIND_ALT, eq.WIND_SPEED


@njit(**_JIT)
def _where(c, a, b):
    return a if c else b


@njit(**_JIT)
def _sign(v):
    return 1.0 if v > 0 else (-1.0 if v < 0 else (0.0 if v == 0 else v))


@njit(**_JIT)
def _layer(hgp):
    idx = 0
    for k in range(1, _LAYER_BASE.size):  # searchsorted(side="right") − 1, clipped to [0, 7]
        if hgp >= _LAYER_BASE[k]:
            idx = k
    return _LAYER_BASE[idx], _LAYER_LAPSE[idx], _LAYER_T[idx], _LAYER_P[idx]


@njit(**_JIT)
def _wind_envelope(h):
    n = _WIND_ALT.size
    if h < _WIND_ALT[0]:
        return _WIND_SPEED[0]
    if h > _WIND_ALT[n - 1]:
        return _WIND_SPEED[n - 1]
    i = 1
    while i < n - 1 and _WIND_ALT[i] <= h:
        i += 1
    return _WIND_SPEED[i - 1] + ((h - _WIND_ALT[i - 1]) / (_WIND_ALT[i] - _WIND_ALT[i - 1])) * (
        _WIND_SPEED[i] - _WIND_SPEED[i - 1])


@njit(**_JIT)
def _all_finite(x):
    for i in range(x.size):
        if not math.isfinite(x[i]):
            return False
    return True


_DRIVER = '''
def run_batch(X0, D0, PRM, n_steps, dt, t_ss, t_end, XF, DF):
    n = X0.shape[0]
    for j in prange(n):
        x = X0[j].copy()
        d = D0[j].copy()
        prm = PRM[j]
        xs = np.empty(NX)
        k = np.empty(NX)
        acc = np.empty(NX)
        sig = np.empty(NS)
        sig_stage = np.empty(NS)
        for i in range(n_steps):
            t = i * dt
            rk4_step(x, t, dt, prm, d, xs, k, acc, sig, sig_stage)
            post(x, acc, sig, d, t, dt, prm, t_ss)
        rhs(x, t_end, prm, d, k, sig)
        update_running(d, sig, t_end, prm, t_ss)
        XF[j] = x
        DF[j] = d
'''


def _build(parallel: bool = True):
    ns: dict = {"__name__": "benchmarks._equations_numba"}
    exec(compile(inspect.getsource(eq), eq.__file__, "exec"), ns)  # noqa: S102
    ns.update(where=_where, sign=_sign, layer=_layer, wind_envelope=_wind_envelope,
              all_finite=_all_finite, prange=prange if parallel else range)
    for name in _MODEL_FUNCTIONS:
        ns[name] = njit(**_JIT)(ns[name])
    exec(compile(_DRIVER, __file__ + ":driver", "exec"), ns)  # noqa: S102
    return njit(parallel=parallel, **_JIT)(ns["run_batch"])


_run_batch = None


def compile_kernel(parallel: bool = True) -> float:
    """Build and compile the kernel (once per process); returns the compile time, s.

    ``parallel=False`` compiles the same model functions with a serial sample loop (the tests
    use it: a shorter compile, the same equations)."""
    global _run_batch
    if _run_batch is not None:
        return 0.0
    t0 = time.perf_counter()
    kernel = _build(parallel)
    x0 = np.zeros((1, eq.NX))
    x0[0, 1] = 30_000.0
    kernel(x0, eq.initial_discrete(1).T.copy(), np.ones((1, eq.NP)), 1, 1e-3, 1.0, 1.0,
           np.empty((1, eq.NX)), np.empty((1, eq.ND)))
    _run_batch = kernel
    return time.perf_counter() - t0


def set_threads(n: int) -> None:
    numba.set_num_threads(n)


def prepare(pb, n: int):
    """Host-side arrays of the ``n`` samples: (X0 (n, NX), D0 (n, ND), PRM (n, NP), rows)."""
    rows = baselines_numpy.param_table(pb, n)
    x0 = eq.initial_state(rows, baselines_numpy.initial_conditions(pb))
    return (np.ascontiguousarray(x0.T), np.ascontiguousarray(eq.initial_discrete(n).T),
            np.ascontiguousarray(rows.T), rows)


def run(pb, n: int, n_steps: int | None = None, dt: float | None = None, prepared=None):
    """Simulate the ``n`` samples → (x_final (NX, n), d_final (ND, n), metrics, status)."""
    compile_kernel()
    n_steps = pb.n_steps if n_steps is None else n_steps
    dt = pb.dt_s if dt is None else dt
    x0, d0, prm, rows = prepare(pb, n) if prepared is None else prepared
    t_end = n_steps * dt
    t_ss = (1.0 - eq.STEADY_STATE_FRACTION) * t_end
    xf, df = np.empty_like(x0), np.empty_like(d0)
    _run_batch(x0, d0, prm, n_steps, dt, t_ss, t_end, xf, df)
    metrics, status = eq.finalize(df.T, rows, dt, t_end)
    return xf.T, df.T, metrics, status
