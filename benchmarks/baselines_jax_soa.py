"""Prototype 6: the engine's equations in component form, in JAX — what the layout costs.

The engine writes its model on 3-vectors and 3×3 matrices (``State.vel_g_mps`` is (3,), the
DCM a (3, 3) ``jnp.array``); under ``vmap`` they become (B, 3) and (B, 3, 3) arrays, whose
slices, stacks and batched 3×3 ``dot``s XLA:CPU executes as separate, partly scalar passes.
This prototype runs the *same equations* in the form of ``benchmarks/_equations.py`` — every
state component and intermediate its own scalar, so under ``vmap`` its own contiguous (B,)
row — with ``jax.numpy``, ``marv_jax.numerics.trig`` and the campaign kernel's machinery (jit of a
vmap
of a ``lax.scan`` over the steps, sharded over one XLA device per core, chunks of 1024).

Outputs of the model functions pass through ``trig.materialize`` (an exact divide) so that XLA
computes each once instead of copying it into every consumer fusion. It covers only the
benchmark scenario's static switches (those of ``_equations.py``) and is not part of the
package: it measures how much faster the engine's vector field would run in this form.
"""

from __future__ import annotations

import functools
import inspect
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from benchmarks import _equations as eq
from benchmarks import baselines_numpy
from marv_jax.engine.kernel import kernel_batch
from marv_jax.model import atmosphere
from marv_jax.numerics import trig

CHUNK = 1024
_MATERIALISED = ("air_data", "aero_force", "aero_moment", "angular_acceleration",
                 "roll_coupling", "roll_coupling_jacobian_hand", "layer", "wind_envelope")


def _materialised(f):
    @functools.wraps(f)
    def g(*args):
        return jax.tree_util.tree_map(trig.materialize, f(*args))
    return g


def _layer(hgp):
    """The US76 layer of ``hgp`` by the package's compare-and-select (atmosphere.us76)."""
    idx = atmosphere._interval(np.append(eq.LAYER_BASE, np.inf), hgp)
    return tuple(atmosphere._select(idx, t, hgp.dtype)
                 for t in (eq.LAYER_BASE, eq.LAYER_LAPSE, eq.LAYER_T, eq.LAYER_P))


def _all_finite(x):
    ok = functools.reduce(jnp.logical_and, [jnp.isfinite(v) for v in x])
    return trig.materialize(ok.astype(x[0].dtype)) != 0.0


def _namespace() -> dict:
    ns: dict = {"__name__": "benchmarks._equations_jax"}
    exec(compile(inspect.getsource(eq), eq.__file__, "exec"), ns)  # noqa: S102
    ns.update(where=jnp.where, sign=jnp.sign, fabs=jnp.abs, maximum=jnp.maximum,
              minimum=jnp.minimum, sqrt=jnp.sqrt, exp=jnp.exp, log=jnp.log, isinf=jnp.isinf,
              logical_not=jnp.logical_not, sin=trig.sin, cos=trig.cos, tan=trig.tan,
              arctan2=trig.atan2, arcsin=lambda u: trig.atan2(u, jnp.sqrt((1.0 - u) * (1.0 + u))),
              layer=_layer, wind_envelope=atmosphere.wind_speed_envelope_mps,
              all_finite=_all_finite)
    for name in _MATERIALISED:
        ns[name] = _materialised(ns[name])
    rhs = ns["rhs"]

    def rhs_materialised(x, t, prm, d, dx, sig):
        rhs(x, t, prm, d, dx, sig)
        dx[:] = [trig.materialize(v) for v in dx]

    post = ns["post"]

    def post_materialised(x, xn, sig, d, *rest):
        xn[:] = [trig.materialize(v) for v in xn]
        post(x, xn, sig, d, *rest)

    ns.update(rhs=rhs_materialised, post=post_materialised)
    return ns


def _one_vehicle(ns, prm, x, d, n_steps, dt, t_ss, t_end):
    def body(carry, i):
        x, d = (list(c) for c in carry)
        t = i * dt
        xs, k, acc = [None] * eq.NX, [None] * eq.NX, [None] * eq.NX
        sig, sig_stage = [None] * eq.NS, [None] * eq.NS
        ns["rk4_step"](x, t, dt, prm, d, xs, k, acc, sig, sig_stage)
        ns["post"](x, acc, sig, d, t, dt, prm, t_ss)
        return (tuple(x), tuple(d)), None

    (x, d), _ = jax.lax.scan(body, (tuple(x), tuple(d)), jnp.arange(n_steps, dtype=dt.dtype))
    x, d = list(x), list(d)
    sig, k = [None] * eq.NS, [None] * eq.NX
    ns["rhs"](x, t_end, prm, d, k, sig)
    ns["update_running"](d, sig, t_end, prm, t_ss)
    return tuple(x), tuple(d)


def kernel(rows: np.ndarray, n_steps: int, dt: float, batch: int):
    """Compiled kernel for ``batch`` samples (a multiple of the device count): the parameter
    rows that vary over the samples are inputs, the others constants →
    (fn(prm (P, batch), x0 (NX, batch), d0 (ND, batch)) → (x (NX, batch), d (ND, batch)),
    the varying row indices, compile s)."""
    varying = [i for i in range(eq.NP) if not np.all(rows[i] == rows[i][0])]
    t_end = n_steps * dt
    t_ss = (1.0 - eq.STEADY_STATE_FRACTION) * t_end
    ns = _namespace()

    def one(pv, x, d):
        prm = [jnp.asarray(rows[i][0]) for i in range(eq.NP)]
        for j, i in enumerate(varying):
            prm[i] = pv[j]
        return _one_vehicle(ns, prm, list(x), list(d), n_steps, jnp.float64(dt),
                            jnp.float64(t_ss), jnp.float64(t_end))

    mesh = Mesh(np.array(jax.devices()), ("b",))
    sh = NamedSharding(mesh, PartitionSpec(None, "b"))
    def batched(pv, x, d):
        xf, df = jax.vmap(one, in_axes=(1, 1, 1), out_axes=0)(pv, x, d)
        return jnp.stack(xf), jnp.stack(df)

    fn = jax.jit(batched, in_shardings=(sh, sh, sh))
    shapes = [jax.ShapeDtypeStruct((m, batch), np.float64, sharding=sh)
              for m in (len(varying), eq.NX, eq.ND)]
    t0 = time.perf_counter()
    compiled = fn.lower(*shapes).compile()
    return compiled, varying, sh, time.perf_counter() - t0


def run(pb, n: int, n_steps: int | None = None, chunk: int = CHUNK, compiled=None):
    """The ``n`` samples of ``pb`` in chunks → (x_final (NX, n), d_final (ND, n), metrics,
    status, compile s)."""
    rows = baselines_numpy.param_table(pb, n)
    n_steps = pb.n_steps if n_steps is None else n_steps
    dt = float(pb.dt_s)
    x0 = eq.initial_state(rows, baselines_numpy.initial_conditions(pb))
    d0 = eq.initial_discrete(n)
    batch = kernel_batch(min(n, chunk), len(jax.devices()))
    fn, varying, sh, compile_s = compiled or kernel(rows, n_steps, dt, batch)

    def padded(a, s):
        part = a[:, s:s + batch]
        pad = batch - part.shape[1]
        part = np.concatenate([part, np.repeat(part[:, -1:], pad, axis=1)], axis=1) if pad \
            else part
        return jax.device_put(np.ascontiguousarray(part), sh)

    outs = []
    for s in range(0, n, batch):
        outs.append((min(batch, n - s), fn(padded(rows[varying], s), padded(x0, s),
                                           padded(d0, s))))
    xs, ds = [], []
    for k, (x, d) in outs:
        xs.append(np.asarray(x)[:, :k])
        ds.append(np.asarray(d)[:, :k])
    x, d = np.concatenate(xs, axis=1), np.concatenate(ds, axis=1)
    metrics, status = eq.finalize(d, rows, dt, n_steps * dt)
    return x, d, metrics, status, compile_s
