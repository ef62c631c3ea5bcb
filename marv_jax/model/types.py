"""Every parameter type of the model, in one place: frozen pytree dataclasses and their enums.

A parameter object is an immutable dataclass whose data fields are array leaves (dispersible,
``vmap``-able over a batch axis) and whose static fields (enums, switches, sizes, step counts)
are part of the tree structure (changing one retraces; changing a leaf does not). The units are
in the names (SI inside; YAML → SI happens once, in ``config``). The functions that use these
types live with the physics (``vehicle``, ``aero``, ``atmosphere``, ``wind``, ``command``,
``tlc``, ``sensors``, ``simulate``), which re-export them under their old names.

This module imports neither JAX nor anything that does: validating a YAML file (``config``)
needs only these definitions, so ``marv run bad.yaml`` answers before JAX has started
(``tree.pytree_dataclass`` registers each class with JAX when JAX is imported).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from marv_jax.numerics.tree import pytree_dataclass, static_field

if TYPE_CHECKING:  # annotations only: no JAX at run time
    import jax.numpy as jnp


# --- vehicle and actuator (docs/model.md §5, §6, §6a, §9) -----------------------------------------

_CONE_BASE_RADIUS_M = 0.60


@pytree_dataclass
class Vehicle:
    """Mass properties and reference geometry (docs/model.md §5, §6a, §9). All scalars.

    The shell's inertia tensor about O is (docs/model.md §6a, ``dynamics.shell_inertia``)

        J = [[J_x, −J_xy, −J_xz], [−J_xy, J_y, −J_yz], [−J_xz, −J_yz, J_z]]

    with the products of inertia J_xy = ∫ x y dm, J_xz = ∫ x z dm, J_yz = ∫ y z dm (J_xy > 0
    when more of the shell's mass lies where x y > 0, and so on). J must be positive definite;
    nothing here checks it.

    O is the shell's centre of mass; the aerodynamic moment coefficients (eq. 14) are referenced
    to the geometric (symmetry) axis at the axial station of O. ``cm_y_m``, ``cm_z_m`` place O
    off that axis: the axis point is at −c from O, c = (0, c_y, c_z) in body axes, and the
    moment about O gains −c × F_b (``dynamics.rotational_rhs``).
    """

    mass_kg: float = 900.0  # shell mass M
    moving_mass_kg: float = 100.0  # moving mass m
    inertia_x_kgm2: float = 150.0  # J_x of the shell about O
    inertia_y_kgm2: float = 600.0
    inertia_z_kgm2: float = 600.0
    moving_mass_inertia_kgm2: float = 0.0  # J_m0 (isotropic) of the mass about its own centre
    length_m: float = 3.4  # reference length L
    ref_area_m2: float = math.pi * _CONE_BASE_RADIUS_M**2  # reference area S
    track_x_m: float = 0.0  # fixed axial offset l of the mass track
    # Hardware non-idealities (docs/model.md §6a); 0 = the ideal shell, bitwise the old model.
    inertia_xy_kgm2: float = 0.0  # J_xy = ∫ x y dm of the shell about O (enters J as −J_xy)
    inertia_xz_kgm2: float = 0.0  # J_xz = ∫ x z dm
    inertia_yz_kgm2: float = 0.0  # J_yz = ∫ y z dm
    cm_y_m: float = 0.0  # c_y: the shell's centre of mass O off the geometric axis, body y
    cm_z_m: float = 0.0  # c_z: ... body z


class AeroModel(enum.StrEnum):
    """Where the aerodynamic coefficients come from (``Aero.model``, docs/model.md §4a):
    ``analytic`` — the constants of paper eqs. (11) and (14); ``table`` — each coefficient
    tabulated over (Mach, α, β) in a file and interpolated multilinearly."""

    ANALYTIC = "analytic"
    TABLE = "table"


# The coefficients of a table (docs/model.md §4a), in the order of ``AeroTable.values``: the
# static force and moment coefficients and the damping derivatives of eqs. (11) and (14).
# c_x is the drag (positive, along −x_v), c_y the lift, c_z the side force; m_x, m_y, m_z the
# static moments about O; the rest multiply ω̄ = ωL/V and ᾱ̇, β̄̇ as in eq. (14).
TABLE_COEFFICIENTS = ("cx", "cy", "cz", "mx", "my", "mz", "mx_wx", "mx_wy", "my_wy", "mz_wz",
                      "my_betadot", "mz_alphadot")
# Columns a table may leave out (then 0 everywhere): the terms the default model has at 0.
TABLE_OPTIONAL = ("mx_wy", "my_betadot", "mz_alphadot")


@pytree_dataclass
class AeroTable:
    """Tabulated coefficients (docs/model.md §4a): the axes ``mach`` (n_M,), ``alpha_rad``
    (n_α,), ``beta_rad`` (n_β,), each strictly increasing with ≥ 2 points, and ``values``
    (n_c, n_M, n_α, n_β), n_c = len(TABLE_COEFFICIENTS), dimensionless. Empty (0 points) for
    the analytic model. Array leaves; the grid's sizes are the arrays' (static) shapes."""

    mach: jnp.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0,)))
    alpha_rad: jnp.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0,)))
    beta_rad: jnp.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0,)))
    values: jnp.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros((len(TABLE_COEFFICIENTS), 0, 0, 0)))


@pytree_dataclass
class AeroTableFactors:
    """Per-coefficient factors k_c of the table model, c = k_c c_table(M, α, β) + δ_c
    (docs/model.md §4a): dispersible leaves (YAML ``aero.table_factors.cy``), one per name of
    ``TABLE_COEFFICIENTS``."""

    cx: float = 1.0
    cy: float = 1.0
    cz: float = 1.0
    mx: float = 1.0
    my: float = 1.0
    mz: float = 1.0
    mx_wx: float = 1.0
    mx_wy: float = 1.0
    my_wy: float = 1.0
    mz_wz: float = 1.0
    my_betadot: float = 1.0
    mz_alphadot: float = 1.0


@pytree_dataclass
class AeroTableOffsets:
    """Per-coefficient offsets δ_c of the table model, c = k_c c_table(M, α, β) + δ_c
    (docs/model.md §4a): dispersible leaves (YAML ``aero.table_offsets.mz``)."""

    cx: float = 0.0
    cy: float = 0.0
    cz: float = 0.0
    mx: float = 0.0
    my: float = 0.0
    mz: float = 0.0
    mx_wx: float = 0.0
    mx_wy: float = 0.0
    my_wy: float = 0.0
    mz_wz: float = 0.0
    my_betadot: float = 0.0
    mz_alphadot: float = 0.0


@pytree_dataclass
class Aero:
    """Aerodynamic coefficients of paper eqs. (11) and (14); angles in rad, rates normalised.

    ``model`` (static, :class:`AeroModel`): ``analytic`` uses the constants above; ``table``
    uses instead ``table`` (read from the file that YAML ``aero.table`` names) scaled by
    ``table_factors`` and shifted by ``table_offsets`` (docs/model.md §4a).
    """

    cx0: float = 0.08
    cx_alpha2: float = 0.91  # per rad²
    cx_beta2: float = 0.91  # per rad²
    cy0: float = 0.0
    cy_alpha: float = 1.94  # per rad
    cz0: float = 0.0
    cz_beta: float = -1.94  # per rad
    mx0: float = 0.0
    mx_beta: float = -0.01
    mx_wx: float = -0.01  # per unit ω̄_x = ω_x L / V
    mx_wy: float = 0.0
    my_beta: float = -0.078
    my_wy: float = -0.12
    my_betadot: float = 0.0
    mz0: float = 0.006807
    mz_alpha: float = -0.078
    mz_wz: float = -0.12
    mz_alphadot: float = 0.0
    model: AeroModel = static_field(AeroModel.ANALYTIC)
    table: AeroTable = dataclasses.field(default_factory=AeroTable, metadata={"file": True})
    table_factors: AeroTableFactors = AeroTableFactors()
    table_offsets: AeroTableOffsets = AeroTableOffsets()


@pytree_dataclass
class Actuator:
    """Moving-mass position servo of docs/model.md §6 (one servo per moving axis, same parameters).

    ``ideal`` (static) replaces the servo by r ≡ r_c with no limits and no mass-motion reaction
    terms (Ṗ = P̈ = 0): what the paper's controller does when authority is unlimited.
    ``smooth`` (static) replaces both clips by a C^∞ soft clip (corner width 1 % of the limit):
    the differentiable surrogate that the worst-case search climbs (``marv worst-case``).
    Under ``smooth`` the dead zone uses the same soft clip and the quantiser passes the gradient
    straight through (docs/model.md §6a); friction is smooth (tanh) in both modes.
    Stability of the friction term under RK4: dt·(2ζ_aω_a + friction/friction_speed) < 2.78
    (``types.friction_stiffness_problem``). The drive's force and power limits (§6b) clip the
    servo's acceleration before the friction; under ``smooth`` by the soft clip, and not at all
    with ``ideal``.
    """

    omega_a: float = 300.0  # rad/s
    zeta_a: float = 0.7
    rate_max_mps: float = 2.0
    r_max_m: float = 0.5  # command limit
    r_stop_m: float = 0.55  # physical stroke: past it a run gets a status
    # Hardware non-idealities (docs/model.md §6a, ``actuator.servo_accel_mps2``); 0 = ideal, and
    # at 0 each leaves the servo's output bitwise unchanged.
    friction_mps2: float = 0.0  # Coulomb friction deceleration of the mass f_c, m/s²
    friction_speed_mps: float = 0.005  # v_s of the smooth sign tanh(ṙ/v_s), m/s
    deadband_m: float = 0.0  # total width of the position-error dead zone (play), m
    quantum_m: float = 0.0  # resolution of the servo's position feedback, m
    # The drive's limits (docs/model.md §6b, ``actuator.drive_accel_mps2``): its force
    # |F| = m|a_d| ≤ F_max and its power |F ṙ| ≤ P_max. +∞ (the default) is no limit, and then the
    # servo's output is bitwise that of §6a.
    force_max_n: float = math.inf  # F_max, N
    power_max_w: float = math.inf  # P_max, W
    ideal: bool = static_field(False)
    smooth: bool = static_field(False)


# Classical RK4 on ẏ = λy, λ < 0 real, is stable (and its step factor positive, so the decay is
# monotone) for λ·dt > −2.785293 (the real root of 1 + z/2 + z²/6 + z³/24 = 0).
RK4_REAL_STABILITY_LIMIT = 2.785293


def friction_stiffness_problem(omega_a: float, zeta_a: float, friction_mps2: float,
                               friction_speed_mps: float, dt_s: float) -> str | None:
    """None, or why RK4 at ``dt_s`` is unstable for the servo with this friction (plain floats;
    for a configuration check): dt·(2ζ_aω_a + f_c/v_s) ≥ 2.785 (``friction_accel_mps2``)."""
    stiffness = 2.0 * zeta_a * omega_a + friction_mps2 / friction_speed_mps
    if stiffness * dt_s < RK4_REAL_STABILITY_LIMIT:
        return None
    return (f"the servo's damping 2ζ_aω_a + friction_mps2/friction_speed_mps = {stiffness:g} /s "
            f"times sim.dt_s = {dt_s:g} s is {stiffness * dt_s:.3g}, past RK4's stability limit "
            f"{RK4_REAL_STABILITY_LIMIT:.3f}: raise friction_speed_mps or lower friction_mps2")


# --- atmosphere (docs/model.md §3, §3b) -----------------------------------------------------------

class DensityModel(enum.StrEnum):
    """``constant``: ρ = k_ρ ρ_US76(h); ``layered``: ρ = k_ρ exp(σ_ρ z(h)) ρ_US76(h), z a
    Gauss–Markov profile in altitude drawn per sample (docs/model.md §3b)."""

    CONSTANT = "constant"
    LAYERED = "layered"


@pytree_dataclass
class Atmosphere:
    """Density dispersion: ρ = density_factor · ρ_US76(h) (the paper disperses ±10 %), times
    exp(σ_ρ z(h)) with σ_ρ = ``layered_std`` and vertical correlation length
    ``correlation_length_m`` when ``model`` (static) is layered."""

    density_factor: float = 1.0
    layered_std: float = 0.0
    correlation_length_m: float = 5_000.0
    model: DensityModel = static_field(DensityModel.CONSTANT)


# --- wind, gusts, turbulence (docs/model.md §3, §3b–§3d) ------------------------------------------

FT_M = 0.3048


class WindModel(enum.StrEnum):
    """``envelope``: the Table 1 envelope scaled and turned (paper §5); ``layered``: a sampled
    profile below the envelope (docs/model.md §3b)."""

    ENVELOPE = "envelope"
    LAYERED = "layered"


class GustShape(enum.StrEnum):
    """1 − cosine discrete gust (docs/model.md §3c): ``pulse`` (FAR/CS 25.341, up and back down
    over 2d) or ``ramp`` (MIL-F-8785C discrete gust: up over d, then held)."""

    OFF = "off"
    PULSE = "pulse"
    RAMP = "ramp"


class GustOnset(enum.StrEnum):
    """When the gust starts: the first time h ≤ ``onset_alt_m``, or at t = ``onset_time_s``."""

    ALTITUDE = "altitude"
    TIME = "time"


class TurbulenceIntensity(enum.StrEnum):
    """σ(h) of the Dryden turbulence: MIL-HDBK-1797's high-altitude table at a probability of
    exceedance of 10⁻² (light), 10⁻³ (moderate) or 10⁻⁵ (severe), or a constant ``sigma_mps``
    (custom)."""

    OFF = "off"
    LIGHT = "light"
    MODERATE = "moderate"
    SEVERE = "severe"
    CUSTOM = "custom"


@pytree_dataclass
class Wind:
    """The wind profile (docs/model.md §3, §3b).

    ``scale`` k_w (1 = the Table 1 envelope, 0 = calm) and ``azimuth_rad`` χ₀ (the direction
    the wind blows *towards*, from down-range x_g towards cross-range z_g). ``model`` (static):
    the envelope ``scale · W(h) (cos χ₀, 0, sin χ₀)``, or a layered profile with speed
    ``scale · k(h) · W(h)``, k a uniform Gauss–Markov factor of vertical correlation length
    ``correlation_length_m``, and direction χ₀ + ``direction_std_rad`` · z'(h).
    ``knot_spacing_m`` (static) spaces the layered knots; it divides 1 km, so the grid holds
    every Table 1 altitude.
    """

    scale: float = 0.0
    azimuth_rad: float = 0.0
    direction_std_rad: float = 0.0
    correlation_length_m: float = 5_000.0
    model: WindModel = static_field(WindModel.ENVELOPE)
    knot_spacing_m: float = static_field(1_000.0)


@pytree_dataclass
class Gust:
    """A 1 − cosine discrete gust (docs/model.md §3c): amplitude A, length d (half-length of a
    pulse, rise length of a ramp), onset, direction ê = (cos e cos a, sin e, cos e sin a) in
    ground axes (a = ``azimuth_rad`` from x_g towards z_g, e = ``elevation_rad`` up)."""

    amplitude_mps: float = 0.0
    length_m: float = 500.0
    onset_alt_m: float = 40_000.0
    onset_time_s: float = 0.0
    azimuth_rad: float = 0.5 * math.pi
    elevation_rad: float = 0.0
    shape: GustShape = static_field(GustShape.OFF)
    onset: GustOnset = static_field(GustOnset.ALTITUDE)


@pytree_dataclass
class Turbulence:
    """Dryden turbulence (docs/model.md §3d, MIL-F-8785C notation: L_u = L_v = L_w = L).

    σ = ``scale`` · σ(h) of ``intensity`` (static), or ``scale`` · ``sigma_mps`` for custom;
    ``length_m`` L (1750 ft above 2000 ft); ``tick_s`` (static) the period of the noise grid.
    """

    scale: float = 1.0
    sigma_mps: float = 0.0
    length_m: float = 1_750.0 * FT_M
    intensity: TurbulenceIntensity = static_field(TurbulenceIntensity.OFF)
    tick_s: float = static_field(0.004)


@pytree_dataclass
class Draws:
    """A sample's realisation of the layered profiles, drawn once per run from its key.

    wind_knots_mps (n, 2): horizontal wind (x_g, z_g) at the knots of :func:`knot_altitudes_m`
    ((0, 2) unless the wind is layered); log_density_knots (n,): σ_ρ z_ρ at the knots ((0,)
    unless the density is layered).

    ``normals`` (static, default False): the arrays are not the knots yet but the standard
    normals ε the knots are made from (wind_knots_mps (n, 2): the ε of the wind speed and of the
    direction; log_density_knots (n,): the ε of the density), which otherwise come from the
    sample's key (``wind.draw``): a scenario's ``air_normals`` and ``marv rare``'s air
    coordinates set them. ``simulate.with_draws`` turns them into knots.
    """

    wind_knots_mps: jnp.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros((0, 2)))
    log_density_knots: jnp.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0,)))
    normals: bool = static_field(False)


def spacing_problem(spacing_m: float) -> str | None:
    """Why ``spacing_m`` cannot space the knots (None if it can): it must divide 1 km."""
    if not spacing_m > 0:
        return "must be > 0"
    ratio = 1_000.0 / spacing_m
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        return ("must divide 1000 m (e.g. 1000, 500, 250), so that the knots hold every "
                "Table 1 altitude")
    return None


# --- roll command (docs/model.md §7) --------------------------------------------------------------

class CommandProfile(enum.StrEnum):
    """The roll command's shape (``Command.profile``)."""

    STEP = "step"
    RAMP = "ramp"
    STEPS = "steps"


class CommandTrigger(enum.StrEnum):
    """What starts the command (``Command.trigger``)."""

    TIME = "time"
    DYNAMIC_PRESSURE = "dynamic_pressure"
    ALTITUDE = "altitude"


PROFILES = tuple(m.value for m in CommandProfile)
TRIGGERS = tuple(m.value for m in CommandTrigger)


@pytree_dataclass
class Command:
    """Roll command (angles in rad, times in s).

    profile (static): "step" (to ``final_rad``), "ramp" (at ``rate_radps`` to ``final_rad``),
    "steps" (piecewise constant: ``step_values_rad[k]`` from τ ≥ ``step_times_s[k]``).
    shaped (static): pass the profile through the prefilter ω_c = ``shaping_omega``,
    ζ_c = ``shaping_zeta``; otherwise the raw profile is the reference γ̄.
    trigger (static): "time" (t_c = ``time_s``), "dynamic_pressure" (q ≥ ``trigger_q_pa``),
    "altitude" (h ≤ ``trigger_alt_m``).
    """

    final_rad: float = float(np.deg2rad(40.0))
    rate_radps: float = float(np.deg2rad(20.0))
    step_times_s: jnp.ndarray = dataclasses.field(default_factory=lambda: np.zeros(1))
    step_values_rad: jnp.ndarray = dataclasses.field(
        default_factory=lambda: np.full(1, np.deg2rad(40.0)))
    shaping_omega: float = 10.0
    shaping_zeta: float = 1.0
    time_s: float = 0.0
    trigger_q_pa: float = 1.0e5
    trigger_alt_m: float = 30_000.0
    profile: CommandProfile = static_field(CommandProfile.STEP)
    shaped: bool = static_field(False)
    trigger: CommandTrigger = static_field(CommandTrigger.TIME)


# --- roll autopilot (paper §4–§5, docs/model.md §7, §7a) ------------------------------------------

class ControllerKind(enum.StrEnum):
    """The roll autopilot (``Controller.kind``)."""

    TLC = "tlc"
    TLC_DOB = "tlc_dob"
    PD = "pd"
    OPEN_LOOP = "open_loop"
    PLUGIN = "plugin"


class ReferenceSource(enum.StrEnum):
    """Where γ̄̇, γ̄̈ come from (``Controller.reference``)."""

    DIFFERENTIATOR = "differentiator"
    PREFILTER = "prefilter"


class Bandwidth(enum.StrEnum):
    """How ω_n is scheduled (``Controller.bandwidth``)."""

    CONSTANT = "constant"
    EXPONENTIAL = "exponential"
    DYNAMIC_PRESSURE = "dynamic_pressure"


class LoopClosure(enum.StrEnum):
    """How the roll loop closes at t = 0 (``Controller.loop_closure``, docs/model.md §7c).

    ``bumpless``: the flight software starts every reference-filter state from its own first
    reading — γ̄(0) = γ_m, γ̄̇(0) = γ̇_m (the Euler roll rate of the reading), γ̄̈(0) the reference
    filter's own acceleration there, the pseudo-differentiators at the values that give those
    outputs, the observer at (γ̇_m, 0) — so that the feedback part of the mass command is zero
    at t = 0. ``zero_rate``: the reference starts at rest, (γ_m, 0, γ_m, 0), whatever the
    vehicle's roll rate (a step of k₂·γ̇_m in the command at t = 0): the engine's start before
    2026-12-24, kept as a named alternative.
    """

    BUMPLESS = "bumpless"
    ZERO_RATE = "zero_rate"


class Capture(enum.StrEnum):
    """The capture phase between the loop closure and the manoeuvre (``Controller.capture``,
    docs/model.md §7c). ``authority``: until the command time the reference is a separate,
    critically damped filter from the first reading (γ_m, γ̇_m) to rest on the held roll, of
    bandwidth ω_cap = min(``capture_omega_max``, κ γ̈_max / (2|γ̇_m|)), κ =
    ``capture_authority``, γ̈_max = |g_f| r_max of the controller's own model at the first
    reading: its largest feed-forward, 2 ω_cap |γ̇_m| / |g_f| at t = 0, is κ r_max. At the
    command the prefilter's states carry over (bumpless). ``none``: the manoeuvre's reference
    from t = 0. Only with ``loop_closure: bumpless``."""

    AUTHORITY = "authority"
    NONE = "none"


KINDS = tuple(m.value for m in ControllerKind)
REFERENCES = tuple(m.value for m in ReferenceSource)
BANDWIDTHS = tuple(m.value for m in Bandwidth)


@pytree_dataclass
class Controller:
    """Roll-autopilot parameters (paper §5: ζ = 0.8, ω_n = 50 rad/s, ω_diff = 10 rad/s).

    kind (static): "tlc", "tlc_dob" (TLC plus a disturbance observer that estimates and cancels
    d_s: the paper's future work (i)), "pd" (fixed gains designed at dynamic pressure
    ``pd_design_q_pa`` and the nominal trim) or "open_loop" (the mass follows the scenario's
    open-loop command).
    feedforward (static): include the nominal control r̄ of eq. (20).
    reference (static): γ̄̇, γ̄̈ from the cascaded pseudo-differentiators of eq. (21) or from the
    prefilter's own states (a consistent reference; needs a shaped command).
    bandwidth (static): ω_n constant; "exponential": ω_n(t) = ω_f + (ω_n − ω_f) e^{−t/τ} with
    ω_f = ``omega_n_final``, τ = ``omega_n_tau_s``; or "dynamic_pressure" (the paper's future
    work (ii), TVB): ω_n(q) = clip(ω_n √(q/q_ref), ω_min, ω_n) with q_ref = ``tvb_q_ref_pa``,
    ω_min = ``omega_n_min``, q the controller's own estimate — authority grows with q, so the
    bandwidth is lowered where the rate-limited mass cannot follow a 50 rad/s loop.
    ``dob_omega``: the disturbance observer's bandwidth (rad/s).

    The flight computer (docs/model.md §7a): ``rate_hz`` f_c (0 = the continuous law; else the
    law runs once per period T_c = 1/f_c, a whole number of steps, on sampled measurements, its
    output held), ``delay_s`` τ_d (the output's transport delay: whole steps, 0 ≤ τ_d ≤ T_c),
    ``gain_factor`` k_g (multiplies r_c: gain-margin sweeps).

    loop_closure (static): how the filters start at t = 0 (:class:`LoopClosure`, docs/model.md
    §7c); ``bumpless`` by default. capture (static, :class:`Capture`): the capture phase,
    with ``capture_authority`` κ (the fraction of γ̈_max its feed-forward may ask) and
    ``capture_omega_max`` (rad/s, its bandwidth for a vehicle already at rest).

    ``kind: plugin`` (docs/autopilot.md): the roll law is ``plugin`` (static: the object the
    YAML's ``controller.entry`` names, following ``model.autopilot.Autopilot``) with ``gains``
    (its frozen pytree dataclass of array leaves, the YAML's ``controller.gains``); None and
    () for the built-in kinds, whose gains are this dataclass's own fields.
    """

    zeta: float = 0.8
    omega_n: float = 50.0
    omega_diff: float = 10.0
    omega_n_final: float = 50.0
    omega_n_tau_s: float = 1.0
    pd_design_q_pa: float = 25_000.0
    dob_omega: float = 20.0
    tvb_q_ref_pa: float = 2_000_000.0
    omega_n_min: float = 10.0
    rate_hz: float = 0.0
    delay_s: float = 0.0
    gain_factor: float = 1.0
    capture_authority: float = 0.08
    capture_omega_max: float = 5.0
    # () not None: an empty node, so that in_axes (None per leaf) keeps the nominal's leaves
    gains: Any = dataclasses.field(default=(), metadata={"plugin": "gains"})
    kind: ControllerKind = static_field(ControllerKind.TLC)
    feedforward: bool = static_field(True)
    reference: ReferenceSource = static_field(ReferenceSource.DIFFERENTIATOR)
    bandwidth: Bandwidth = static_field(Bandwidth.CONSTANT)
    loop_closure: LoopClosure = static_field(LoopClosure.BUMPLESS)
    capture: Capture = static_field(Capture.AUTHORITY)
    plugin: Any = dataclasses.field(default=None, metadata={"static": True, "plugin": "entry"})


@pytree_dataclass
class NominalModel:
    """What the controller believes: the nominal vehicle, aerodynamics and density factor."""

    vehicle: Vehicle
    aero: Aero
    density_factor: float = 1.0


# --- sensors (docs/model.md §7a) ------------------------------------------------------------------

N_CHANNELS = 10


CHANNELS = ("pitch", "yaw", "roll", "rate_x", "rate_y", "rate_z", "velocity", "altitude")


@pytree_dataclass
class AngleSensor:
    """An attitude angle's error model: bias (rad), noise σ per reading (rad), lag τ (s)."""

    bias_rad: float = 0.0
    noise_rad: float = 0.0
    lag_s: float = 0.0


@pytree_dataclass
class RateSensor:
    """A gyro's error model: bias (rad/s), noise σ per reading (rad/s), lag τ (s)."""

    bias_radps: float = 0.0
    noise_radps: float = 0.0
    lag_s: float = 0.0


@pytree_dataclass
class VelocitySensor:
    """The navigation velocity's error model: a speed bias along v (m/s), noise σ per ground
    axis per reading (m/s), lag τ (s)."""

    bias_mps: float = 0.0
    noise_mps: float = 0.0
    lag_s: float = 0.0


@pytree_dataclass
class AltitudeSensor:
    """The altitude's error model: bias (m), noise σ per reading (m), lag τ (s)."""

    bias_m: float = 0.0
    noise_m: float = 0.0
    lag_s: float = 0.0


class SensorModel(enum.StrEnum):
    """How the attitude and body rates are read (docs/model.md §7a, §7d): ``white`` — each
    channel its own bias, white noise per reading and lag; ``ins`` — a strapdown navigation
    solution: rate gyros with scale-factor, misalignment, turn-on bias, Gauss–Markov bias
    instability, angle random walk and quantisation, and the attitude their integral from an
    aligned start (a correlated, wandering error)."""

    WHITE = "white"
    INS = "ins"


class InsGrade(enum.StrEnum):
    """The gyro grade (docs/model.md §7d): ``navigation`` and ``tactical`` fill the angle random
    walk, the bias instability and its correlation time that the YAML leaves unset with the
    values of :data:`INS_GRADES`; ``custom`` takes the file's numbers (unset: 0, τ 3600 s)."""

    NAVIGATION = "navigation"
    TACTICAL = "tactical"
    CUSTOM = "custom"


# The grades' numbers, in YAML units (°/√h, °/h, s), chosen inside the ranges of
# docs/model.md §7d (IEEE Std 952 terms; Groves 2013, ch. 4): filled in by ``config`` where the
# file leaves them unset.
INS_GRADES = {
    InsGrade.NAVIGATION: {"arw_deg_rthr": 0.003, "bias_instability_dph": 0.005,
                          "bias_tau_s": 3600.0},
    InsGrade.TACTICAL: {"arw_deg_rthr": 0.15, "bias_instability_dph": 3.0, "bias_tau_s": 300.0},
}

_DEG_PER_RAD = 180.0 / math.pi


def yaml_unit(default: float, si_suffix: str, yaml_suffix: str, factor: float):
    """A data field whose YAML key and unit differ from the rule of ``config.yaml_name``: the
    field name's ``si_suffix`` becomes ``yaml_suffix`` in YAML, and a value in YAML is the SI
    value times ``factor`` (e.g. rad/√s → °/√h)."""
    return dataclasses.field(default=default,
                             metadata={"yaml": (si_suffix, yaml_suffix, factor)})


_RTS_TO_RTHR = _DEG_PER_RAD * 60.0  # rad/√s → °/√h (√h = 60 √s)
_RADPS_TO_DPH = _DEG_PER_RAD * 3600.0  # rad/s → °/h


def _dph(default=0.0):
    return yaml_unit(default, "_radps", "_dph", _RADPS_TO_DPH)


def _ppm(default=0.0):
    return yaml_unit(default, "", "_ppm", 1e6)


def _urad(default=0.0):
    return yaml_unit(default, "_rad", "_urad", 1e6)


@pytree_dataclass
class Ins:
    """The strapdown INS's gyro triad and alignment (docs/model.md §7d), SI inside.

    ``arw_rad_rts`` N, angle random walk (rad/√s; YAML ``arw_deg_rthr``, °/√h);
    ``bias_instability_radps`` B, the IEEE 952 bias-instability coefficient (YAML
    ``bias_instability_dph``): a first-order Gauss–Markov bias of σ_GM = 1.076 B whose Allan
    deviation peaks at the flicker floor 0.664 B; ``bias_tau_s`` τ_BI its correlation time;
    ``turn_on_bias_*_radps`` b₀ per axis (YAML ``_dph``); ``scale_factor_*`` the diagonal of S
    (a ratio; YAML ``_ppm``); ``misalignment_ij_rad`` S_ij, the sensitivity of gyro i to ω_j
    (YAML ``_urad``); ``alignment_*_rad`` δφ(0), the initial attitude error about each body axis
    (YAML ``_deg``); ``quantum_rad`` the angle-increment quantum of one count (YAML ``_arcsec``;
    0 = none): the rate read is quantised to quantum/tick_s. ``grade`` (static): see
    :class:`InsGrade`.
    """

    arw_rad_rts: float = yaml_unit(0.0, "_rad_rts", "_deg_rthr", _RTS_TO_RTHR)
    bias_instability_radps: float = _dph()
    bias_tau_s: float = 3600.0
    turn_on_bias_x_radps: float = _dph()
    turn_on_bias_y_radps: float = _dph()
    turn_on_bias_z_radps: float = _dph()
    scale_factor_x: float = _ppm()
    scale_factor_y: float = _ppm()
    scale_factor_z: float = _ppm()
    misalignment_xy_rad: float = _urad()
    misalignment_xz_rad: float = _urad()
    misalignment_yx_rad: float = _urad()
    misalignment_yz_rad: float = _urad()
    misalignment_zx_rad: float = _urad()
    misalignment_zy_rad: float = _urad()
    alignment_x_rad: float = 0.0
    alignment_y_rad: float = 0.0
    alignment_z_rad: float = 0.0
    quantum_rad: float = yaml_unit(0.0, "_rad", "_arcsec", _DEG_PER_RAD * 3600.0)
    grade: InsGrade = static_field(InsGrade.NAVIGATION)


@pytree_dataclass
class Sensors:
    """Error models of every channel the autopilot reads (docs/model.md §7a); all zero by
    default (the controller reads the true state). ``tick_s`` (static): the noise grid of the
    continuous law, a whole number of steps, and of the INS's driving noise (either law).
    ``model`` (static): how attitude and rates are read (:class:`SensorModel`); ``ins``: the
    INS's parameters (used only with ``model: ins``, docs/model.md §7d)."""

    roll: AngleSensor = AngleSensor()
    pitch: AngleSensor = AngleSensor()
    yaw: AngleSensor = AngleSensor()
    rate_x: RateSensor = RateSensor()
    rate_y: RateSensor = RateSensor()
    rate_z: RateSensor = RateSensor()
    velocity: VelocitySensor = VelocitySensor()
    altitude: AltitudeSensor = AltitudeSensor()
    tick_s: float = static_field(0.001)
    model: SensorModel = static_field(SensorModel.WHITE)
    ins: Ins = Ins()


# --- one run: initial condition, open-loop command, switches, Params ------------------------------

class TrimTo(enum.StrEnum):
    """What the initial attitude is trimmed to (docs/model.md §3a): ``air`` — α = α_trim,
    β = 0 against the air-relative velocity v_g − w(h₀, 0), as a vehicle that has weather-vaned
    into the local air; ``ground`` — against the inertial velocity, which in wind is a step gust
    of |w(h₀)| at t = 0."""

    AIR = "air"
    GROUND = "ground"


class Handover(enum.StrEnum):
    """How the hand-over state's body rates are given (``Initial.handover``, docs/model.md §3e).

    ``body_rates``: ``wx``, ``wy``, ``wz`` are the body rates at t = 0, about the trim offset
    by ``alpha_offset`` (β = 0). ``coning``: the residual motion of the exo-atmospheric
    control as a state of the vehicle's own angular motion — the attitude error about the trim
    (``alpha_offset``, ``beta_offset``), the roll rate ``wx`` and the angle-of-attack and
    sideslip rates (``alpha_rate``, ``beta_rate``); the pitch and yaw body rates are those that
    give these α̇, β̇ at t = 0 with the roll rate (at α ≠ 0 a roll rate alone moves β), so that
    angles and rates are one consistent state, not a trim plus independent rates."""

    BODY_RATES = "body_rates"
    CONING = "coning"


@pytree_dataclass
class Initial:
    """Initial condition (SI, rad). With ``trim`` (static) the attitude is solved so that
    α = α_trim + ``alpha_offset_rad`` and β = 0 (β = ``beta_offset_rad`` with ``handover:
    coning``) at the given roll against the velocity that ``trim_to`` (static) names; otherwise
    pitch/yaw are used. The inertial velocity is set by ``speed_mps``, ``flight_path_rad`` and
    ``heading_rad`` either way. ``handover`` (static, :class:`Handover`): how the body rates at
    t = 0 are given."""

    alt_m: float = 50_000.0
    speed_mps: float = 7_000.0
    flight_path_rad: float = -0.17453292519943295  # −10°: descending (docs/model.md §8)
    heading_rad: float = 0.0
    x_m: float = 0.0
    z_m: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    roll_rad: float = 0.0
    alpha_offset_rad: float = 0.0
    wx_radps: float = 0.0
    wy_radps: float = 0.0
    wz_radps: float = 0.0
    mass_y_m: float = 0.0
    mass_z_m: float = 0.0
    mass_vy_mps: float = 0.0
    mass_vz_mps: float = 0.0
    beta_offset_rad: float = 0.0
    alpha_rate_radps: float = 0.0
    beta_rate_radps: float = 0.0
    trim: bool = static_field(True)
    trim_to: TrimTo = static_field(TrimTo.AIR)
    handover: Handover = static_field(Handover.BODY_RATES)


@pytree_dataclass
class MassAxisCommand:
    """Open-loop mass command on one axis: offset + step·H(t − t_step) + A sin(2πft + φ), m."""

    offset_m: float = 0.0
    step_m: float = 0.0
    step_time_s: float = 0.0
    amplitude_m: float = 0.0
    frequency_hz: float = 0.0
    phase_rad: float = 0.0


@pytree_dataclass
class MassCommand:
    """The open-loop mass command (``MassAxisCommand`` per axis): the y axis's (q_c) always,
    the z axis's (r_c) with ``controller.kind: open_loop`` in place of the roll law."""

    y: MassAxisCommand = MassAxisCommand()
    z: MassAxisCommand = MassAxisCommand()


@pytree_dataclass
class Environment:
    """Static switches: aerodynamics, gravity and wind on/off; α̇/β̇ moment terms evaluated;
    the flight software (docs/model.md §7a): ``sampled`` (the law runs on a flight computer of
    ``controller.rate_hz``), ``sensors`` (the controller reads through the sensor model),
    ``delay_steps`` (the longest output delay of any sample, steps: the output buffer's length);
    ``drive_limits``: the mass's drive is limited in force and power (docs/model.md §6b; set
    where ``actuator.force_max_n`` or ``power_max_w`` is finite or dispersed). Off, the servo is
    computed as before the limits existed, bitwise, whatever the two values hold.
    ``servo_hardware``: the servo's hardware terms (docs/model.md §6a: friction, dead zone,
    quantised feedback) are evaluated; off (set where all three are 0 and undispersed), the
    servo is computed without them: the same numbers, bitwise, fewer operations. On by default,
    so that a hand-built ``Params`` never drops a term it holds.
    """

    aerodynamics: bool = static_field(True)
    gravity: bool = static_field(True)
    wind: bool = static_field(True)
    unsteady_aero: bool = static_field(False)
    sampled: bool = static_field(False)
    sensors: bool = static_field(False)
    delay_steps: int = static_field(0)
    drive_limits: bool = static_field(False)
    servo_hardware: bool = static_field(True)


# --- user requirements: a reduction of a signal over a window (docs/model.md §10b) ----------------

class RequirementSignal(enum.StrEnum):
    """A signal a requirement reduces (docs/model.md §10b): its YAML name. ``SIGNAL_UNITS``
    gives the scan's signal it is read from, its unit in a row column's name and the factor
    SI → that unit."""

    TRACKING_ERROR = "tracking_error"  # γ − γ̄, the roll against the reference
    ROLL = "roll"
    ROLL_RATE = "roll_rate"
    ROLL_COMMAND = "roll_command"
    ROLL_REFERENCE = "roll_reference"
    MASS_POSITION = "mass_position"
    MASS_RATE = "mass_rate"
    MASS_COMMAND = "mass_command"
    ACTUATOR_FORCE = "actuator_force"
    ACTUATOR_POWER = "actuator_power"
    ALPHA = "alpha"
    BETA = "beta"
    DYNAMIC_PRESSURE = "dynamic_pressure"
    ALTITUDE = "altitude"
    SPEED = "speed"
    MACH = "mach"


_DEG = 180.0 / math.pi
# signal → (the scan's signal, ``None`` for γ − γ̄ (derived); its unit in a column name ('' for
# a number); the factor SI → that unit, also YAML's unit of a threshold)
SIGNAL_UNITS: dict[RequirementSignal, tuple[str | None, str, float]] = {
    RequirementSignal.TRACKING_ERROR: (None, "deg", _DEG),
    RequirementSignal.ROLL: ("roll_rad", "deg", _DEG),
    RequirementSignal.ROLL_RATE: ("roll_rate_radps", "dps", _DEG),
    RequirementSignal.ROLL_COMMAND: ("roll_cmd_rad", "deg", _DEG),
    RequirementSignal.ROLL_REFERENCE: ("roll_ref_rad", "deg", _DEG),
    RequirementSignal.MASS_POSITION: ("mass_z_m", "m", 1.0),
    RequirementSignal.MASS_RATE: ("mass_vz_mps", "mps", 1.0),
    RequirementSignal.MASS_COMMAND: ("mass_cmd_z_m", "m", 1.0),
    RequirementSignal.ACTUATOR_FORCE: ("mass_force_n", "n", 1.0),
    RequirementSignal.ACTUATOR_POWER: ("mass_power_w", "w", 1.0),
    RequirementSignal.ALPHA: ("alpha_rad", "deg", _DEG),
    RequirementSignal.BETA: ("beta_rad", "deg", _DEG),
    RequirementSignal.DYNAMIC_PRESSURE: ("q_pa", "pa", 1.0),
    RequirementSignal.ALTITUDE: ("alt_m", "m", 1.0),
    RequirementSignal.SPEED: ("speed_mps", "mps", 1.0),
    RequirementSignal.MACH: ("mach", "", 1.0),
}


class RequirementReduce(enum.StrEnum):
    """How a requirement reduces its signal over the window's samples (docs/model.md §10b)."""

    MAX_ABS = "max_abs"
    MAX = "max"
    MIN = "min"
    MEAN = "mean"
    INTEGRAL = "integral"  # Σ y·dt over the steps that start in the window (signal unit × s)
    TIME_ABOVE = "time_above"  # Σ dt over those steps with y > threshold, s

    @property
    def upper_bounded(self) -> bool:
        """Whether the natural requirement on it is an upper bound (``min`` is bounded below)."""
        return self is not RequirementReduce.MIN


class RequirementWindow(enum.StrEnum):
    """Which samples a requirement reduces (docs/model.md §10b): the whole flight, before the
    command (t < t_c), after it (t ≥ t_c), or a time span (from_s ≤ t < to_s)."""

    WHOLE = "whole"
    BEFORE_COMMAND = "before_command"
    AFTER_COMMAND = "after_command"
    SPAN = "span"


def requirement_unit(signal: RequirementSignal, reduce: RequirementReduce) -> str:
    """The unit of a requirement's row column, as it ends the column's name ('' for a number):
    the signal's for an extremum or mean, its unit·s for an integral, s for a time above."""
    unit = SIGNAL_UNITS[signal][1]
    if reduce == RequirementReduce.TIME_ABOVE:
        return "s"
    if reduce == RequirementReduce.INTEGRAL:
        return f"{unit}_s" if unit else "s"
    return unit


@pytree_dataclass
class Requirement:
    """A user metric (docs/model.md §10b): ``reduce`` of ``signal`` over ``window``, a row
    column named ``name``. The kinds are static; the span's times (s) and the threshold (the
    signal's SI unit; ``time_above`` only) are scalar leaves."""

    name: str = static_field("requirement")
    signal: RequirementSignal = static_field(RequirementSignal.TRACKING_ERROR)
    reduce: RequirementReduce = static_field(RequirementReduce.MAX_ABS)
    window: RequirementWindow = static_field(RequirementWindow.WHOLE)
    from_s: jnp.ndarray = 0.0
    to_s: jnp.ndarray = math.inf
    threshold_si: jnp.ndarray = 0.0


@pytree_dataclass
class Params:
    """Everything one run depends on. Array leaves can be dispersed; static fields cannot."""

    vehicle: Vehicle = Vehicle()
    aero: Aero = Aero()
    atmosphere: Atmosphere = Atmosphere()
    wind: Wind = Wind()
    gust: Gust = Gust()
    turbulence: Turbulence = Turbulence()
    actuator: Actuator = Actuator()
    initial: Initial = Initial()
    mass_command: MassCommand = MassCommand()
    controller: Controller = Controller()
    command: Command = Command()
    sensors: Sensors = Sensors()
    model: NominalModel = NominalModel(Vehicle(), Aero())
    env: Environment = Environment()
    key: jnp.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2, np.uint32))
    draws: Draws = Draws()
    dt_s: float = static_field(1e-3)
    n_steps: int = static_field(10_000)
    requirements: tuple[Requirement, ...] = ()  # user metrics (docs/model.md §10b)
    # the first step of each noise block when ``key`` is one key per block (B, 2); () with B
    # blocks: equal ones (docs/model.md §3d, ``simulate.noise_key``)
    noise_block_starts: tuple[int, ...] = static_field(())
