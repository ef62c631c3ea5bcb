"""The roll-autopilot protocol and the built-in laws written through it (docs/autopilot.md,
docs/model.md §7).

An autopilot is a jittable law for ONE vehicle (the engine ``vmap``s it): an object with

* ``n_states`` (int, static): the size of its own continuous state s, integrated by the RK4
  with the vehicle's (stored at ``State.ctrl[4:]``, after the four reference-filter states);
* ``Gains`` (a frozen pytree dataclass type, ``numerics.tree.pytree_dataclass``): its gains,
  each an array leaf, each a YAML key ``controller.gains.NAME`` (dispersible);
* ``init(gains, first: FirstReading) -> (n_states,)``: s at t = 0 from the flight software's
  first reading (the loop closure, docs/model.md §7c);
* ``step(gains, law: LawInput) -> (r_c, ṡ)``: the mass command r_c (m, shape ()) and the state's
  rates ṡ (``n_states``,) from the reading, the reference (γ̄, γ̄̇, γ̄̈), s and the controller's
  nominal model.

The engine multiplies r_c by ``controller.gain_factor``, feeds it to the servo (continuous
law) or to the flight computer's hold and delay line (sampled, docs/model.md §7a), and reads
q_c from the open-loop mass command. The built-ins (``tlc``, ``tlc_dob``, ``pd``; TVB is
``tlc`` with ``bandwidth: dynamic_pressure``) are objects of this protocol whose gains are the
``Controller`` itself: :data:`BUILT_IN` maps each ``ControllerKind`` to one. ``open_loop`` has
no law (the mass follows the open-loop command) and is not an autopilot.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from marv_jax.model import atmosphere, tlc
from marv_jax.model.sensors import Measurement
from marv_jax.model.tlc import Reference
from marv_jax.model.types import Bandwidth, Controller, ControllerKind, NominalModel


class FirstReading(NamedTuple):
    """What an autopilot's ``init`` sees at t = 0 (docs/model.md §7c): the first reading's roll
    γ_m (rad) and Euler roll rate γ̇_m (rad/s), both on the closure grid
    (``simulate.on_closure_grid``) with ``loop_closure: bumpless``; with ``zero_rate`` the
    loop closes at rest (γ̇_m = 0 whatever the vehicle's rate). Scalars of the run's dtype (or
    Python floats under ``zero_rate`` without sensors)."""

    roll_rad: Any
    roll_rate_radps: Any


class Reading(NamedTuple):
    """The flight software's reading at one evaluation of the law (docs/model.md §7, §7a).

    measurement: the sensors' ``Measurement`` (attitude (3,) rad, body rates (3,) rad/s,
        inertial velocity (3,) m/s ground axes, altitude () m) — the truth without sensors.
    roll_rad, roll_rate_radps: γ_m (the measured roll) and γ̇_m (its Euler rate), rad, rad/s.
    rho_std_kgpm3, sound_mps: the standard atmosphere at the measured altitude (kg/m³, m/s).
    C_gb (3, 3): ground → body from the measured attitude.
    mass_pos_body_m, mass_vel_body_mps (3,): the moving mass's position and rate in body axes
        (m, m/s; the vehicle reads its own actuator).
    t_s: the time (s).
    """

    measurement: Measurement
    roll_rad: Any
    roll_rate_radps: Any
    rho_std_kgpm3: Any
    sound_mps: Any
    C_gb: Any
    mass_pos_body_m: Any
    mass_vel_body_mps: Any
    t_s: Any


class LawInput(NamedTuple):
    """One evaluation's inputs: the ``reading``, the reference ``ref`` (γ̄, γ̄̇, γ̄̈: rad,
    rad/s, rad/s²), the law's own ``state`` s (``n_states``,) and the controller's nominal
    ``model`` (what it believes: vehicle, aerodynamics, density factor; ``tlc.nominal_roll_model``
    gives its roll channel f_f, g_f at the reading)."""

    reading: Reading
    ref: Reference
    state: Any
    model: NominalModel


@runtime_checkable
class Autopilot(Protocol):
    """A roll law (module docstring; docs/autopilot.md)."""

    n_states: int
    Gains: type

    def init(self, gains: Any, first: FirstReading) -> Any: ...

    def step(self, gains: Any, law: LawInput) -> tuple[Any, Any]: ...


# --- the built-ins -------------------------------------------------------------------------------

def scheduled_spectrum(k: Controller, model: NominalModel, m: Measurement, t_s, rho_std):
    """(λ1, λ2) for a dynamic-pressure bandwidth schedule, from the controller's own estimate
    q̂ = ½ ρ_nom(h) |v_g|² and q̂̇ = q̂ (d ln ρ/dh · ḣ) (V̇ neglected: |V̇/V| ≪ |ρ̇/ρ| in entry);
    None for the other schedules (they depend on t only)."""
    if k.bandwidth != Bandwidth.DYNAMIC_PRESSURE:
        return None
    speed2 = jnp.sum(m.vel_g_mps**2)
    q_hat = 0.5 * model.density_factor * rho_std * speed2
    dlnrho_dh = jax.grad(lambda h: jnp.log(atmosphere.us76(h)[0]))(m.alt_m)
    return tlc.pd_spectrum(k, t_s, q_hat, q_hat * dlnrho_dh * m.vel_g_mps[1])


def roll_channel(law: LawInput):
    """(Coupling, g_f) of the controller's nominal roll channel at the reading (paper eq. 18,
    ``tlc.nominal_roll_model``): f_f = ``tlc.roll_coupling(coupling, γ, γ̇)``, g_f in rad/s²
    per m."""
    r = law.reading
    m = r.measurement
    return tlc.nominal_roll_model(law.model, m.euler_rad, m.omega_radps, r.C_gb @ m.vel_g_mps,
                                  r.rho_std_kgpm3, r.mass_pos_body_m, r.mass_vel_body_mps,
                                  sound_mps=r.sound_mps)


def tlc_channel_command(gains: Controller, law: LawInput):
    """The TLC's mass command r_c (m, paper eq. 24) at the reading, with the nominal roll
    channel it used: (r_c, coupling, g_f) (``roll_channel``)."""
    r = law.reading
    spectrum = scheduled_spectrum(gains, law.model, r.measurement, r.t_s, r.rho_std_kgpm3)
    coupling, g_f = roll_channel(law)
    r_c = tlc.tlc_command_m(gains, coupling, g_f, law.ref, r.roll_rad, r.roll_rate_radps,
                            r.t_s, spectrum)
    return r_c, coupling, g_f


@dataclasses.dataclass(frozen=True)
class TLC:
    """The trajectory-linearisation law of paper eq. (24) (docs/model.md §7); TVB with
    ``bandwidth: dynamic_pressure``. Stateless."""

    n_states: int = 0
    Gains: type = Controller

    def init(self, gains: Controller, first: FirstReading) -> tuple:
        return ()

    def step(self, gains: Controller, law: LawInput):
        r_c, _, _ = tlc_channel_command(gains, law)
        return r_c, jnp.zeros_like(law.state)


@dataclasses.dataclass(frozen=True)
class TLCWithObserver:
    """TLC plus the disturbance observer (``tlc_dob``): s = (ẑ, d̂), the estimate d̂ cancelled
    as −d̂/g_f (docs/model.md §7). Bumpless: ẑ(0) = γ̇_m, d̂(0) = 0."""

    n_states: int = 2
    Gains: type = Controller

    def init(self, gains: Controller, first: FirstReading) -> tuple:
        rate = first.roll_rate_radps
        return rate, 0.0 * rate

    def step(self, gains: Controller, law: LawInput):
        r = law.reading
        r_c, coupling, g_f = tlc_channel_command(gains, law)
        z, d_hat = law.state[0], law.state[1]
        f_f = tlc.roll_coupling(coupling, r.roll_rad, r.roll_rate_radps)
        z_dot, d_hat_dot = tlc.disturbance_observer_rates(gains, f_f, g_f,
                                                          r.mass_pos_body_m[2],
                                                          r.roll_rate_radps, z, d_hat)
        return r_c - d_hat / tlc.safe_gain(g_f), jnp.stack([z_dot, d_hat_dot])


@dataclasses.dataclass(frozen=True)
class FixedGainPD:
    """The fixed-gain PD baseline (``pd``): gains frozen at ``pd_design_q_pa`` and the nominal
    trim (docs/model.md §7). Stateless."""

    n_states: int = 0
    Gains: type = Controller

    def init(self, gains: Controller, first: FirstReading) -> tuple:
        return ()

    def step(self, gains: Controller, law: LawInput):
        r = law.reading
        spectrum = scheduled_spectrum(gains, law.model, r.measurement, r.t_s, r.rho_std_kgpm3)
        r_c = tlc.pd_command_m(gains, law.model, law.ref, r.roll_rad, r.roll_rate_radps, r.t_s,
                               spectrum)
        return r_c, jnp.zeros_like(law.state)


BUILT_IN: dict[ControllerKind, Autopilot] = {
    ControllerKind.TLC: TLC(),
    ControllerKind.TLC_DOB: TLCWithObserver(),
    ControllerKind.PD: FixedGainPD(),
}


def of(k: Controller) -> Autopilot:
    """The autopilot of ``controller`` (static): the plug-in, or the built-in of its kind."""
    if k.kind == ControllerKind.PLUGIN:
        return k.plugin
    return BUILT_IN[k.kind]


def gains_of(k: Controller) -> Any:
    """The gains the autopilot of ``controller`` reads: the plug-in's, or the ``Controller``."""
    return k.gains if k.kind == ControllerKind.PLUGIN else k


def shape_problem(k: Controller, model: NominalModel, dt_s: float = 1e-3) -> str | None:
    """Why the autopilot of ``k`` cannot be flown, or None: its ``init`` and ``step`` traced
    abstractly (``jax.eval_shape``, nothing computed) on a reading of the run's dtype must
    give s(0) of ``n_states`` and (r_c (), ṡ (``n_states``,)) of that dtype. Called at the
    YAML boundary, so that a plug-in's mistake is a ConfigError there, not an error from
    inside the run's trace."""
    law, gains = of(k), gains_of(k)
    n = int(law.n_states)
    dtype = jnp.asarray(k.zeta).dtype  # the run's dtype (every leaf of Params has it)
    z = lambda *shape: jnp.zeros(shape, dtype)  # noqa: E731
    reading = Reading(Measurement(z(3), z(3), z(3), z()), z(), z(), z(), z(), z(3, 3), z(3),
                      z(3), z())

    def both(gains, reading, ref, state, model):
        s0 = law.init(gains, FirstReading(reading.roll_rad, reading.roll_rate_radps))
        s0 = jnp.stack(list(s0)) if isinstance(s0, (tuple, list)) and s0 else s0
        return s0, law.step(gains, LawInput(reading, ref, state, model))

    try:
        s0, out = jax.eval_shape(both, gains, reading, Reference(z(), z(), z()), z(n), model)
    except Exception as exc:  # noqa: BLE001 — any failure of the user's code is reported
        return (f"its init or step cannot be traced ({type(exc).__name__}: "
                f"{' '.join(str(exc).split())[:300]})")
    size = 0 if isinstance(s0, (tuple, list)) else int(np.prod(s0.shape))
    if size != n:
        return f"its init returns {size} states, its n_states is {n}"
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        return "its step must return (r_c, state rates)"
    r_c, rates = out
    if getattr(r_c, "shape", None) != () or r_c.dtype != dtype:
        return (f"its step's r_c must be a scalar of {jnp.dtype(dtype).name}, not "
                f"{getattr(r_c, 'dtype', type(r_c))}{getattr(r_c, 'shape', '')}")
    if getattr(rates, "shape", None) != (n,) or rates.dtype != dtype:
        return (f"its step's state rates must be ({n},) of {jnp.dtype(dtype).name}, not "
                f"{getattr(rates, 'dtype', type(rates))}{getattr(rates, 'shape', '')}")
    return None


def n_states(k: Controller) -> int:
    """The size of the law's own state (static; 0 for ``open_loop``)."""
    return 0 if k.kind == ControllerKind.OPEN_LOOP else int(of(k).n_states)


__all__ = ["FirstReading", "Reading", "LawInput", "Autopilot", "scheduled_spectrum", "roll_channel",
           "tlc_channel_command", "TLC", "TLCWithObserver", "FixedGainPD", "BUILT_IN", "of",
           "gains_of", "shape_problem", "n_states"]
