"""Physics effects (CONTRACT §8) the simulator can switch on, alone or together: the registry.

Every effect is one class (a subclass of :class:`EffectModel`, registered with
:func:`register`) that owns everything about it:

* its parameters with units and ranges (:class:`Param`) and the one ``NAME=VALUE`` sets;
* its stage (:data:`STAGES`): ``command`` (what the servos are told), ``servo`` (how they follow),
  ``medium`` (forces on the body) or ``measurement`` (what the camera reports);
* what it does to the simulator: :meth:`EffectModel.apply` changes the physics knobs
  (:class:`Knobs`) the backends read, :meth:`EffectModel.measure` changes the measured markers;
* a shortcut, when it has one (``shortcut = True``): an effect that is a pure time shift
  (:meth:`EffectModel.time_shift`) and/or a marker transform (:meth:`EffectModel.measure`) of a
  finished run can be applied to a cached replay instead of re-simulating (sim2real.replay);
* its fitting prior for the diagnosis (:meth:`EffectModel.prior`: free parameter, bounds, grid,
  neutral value, search coordinate, Gaussian prior) and the plain words of its explanation.

The effects known today::

    servo_speed_limit  max_speed  rad/s  joints slower than the datasheet under load
    command_latency    delay      s      commands act late (transport, servo processing)
    backlash           width      rad    total dead band in every joint's gear train
    joint_offset       joint, offset     one servo's neutral is off (joint 1..N, offset rad)
    tether_drag        force      N      constant pull on the tail segment towards -x
    friction_scale     scale      -      body-particle friction term C_F times this factor
    camera_scale       scale      -      tracked positions scaled about the camera's ground point
                                         (measurement side, not physics)
    torque_limit       max_torque N m    servo stall torque: a joint stops where the load exceeds it

Build effects in code with :func:`effect` (``effect("backlash", width=0.05)``) or parse the
command line form with :func:`parse_effects` (``"servo_speed_limit=4.6,joint_offset.joint=3,
joint_offset.offset=0.1"``: ``NAME=VALUE`` sets the effect's main parameter, ``NAME.PARAM=VALUE``
any parameter). Unknown names or parameters, missing required parameters and out-of-range values
raise :class:`EffectError` with one clear line. :func:`apply_effects` turns a list into the
:class:`Knobs` the simulator uses, so several effects compose. docs/architecture.md shows a new
effect written as one class.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Iterable, Mapping, Sequence

import numpy as np

from sandswim_core.constants import CONTAINER_LENGTH_M, CONTAINER_WIDTH_M
from sandswim_core.errors import UserError

#: Where an effect acts, in signal order.
STAGES = ("command", "servo", "medium", "measurement")


class EffectError(UserError, ValueError):
    """An effect name, parameter or value is not accepted."""


@dataclass(frozen=True)
class Param:
    """One effect parameter: unit, inclusive range, default (None = required), integer?"""

    unit: str
    lo: float
    hi: float
    default: float | None = None
    integer: bool = False
    doc: str = ""


@dataclass(frozen=True)
class Prior:
    """How the diagnosis fits an effect's free parameter ``param``: bounds (lo, hi) in its unit
    (clipped to the parameter's accepted range), coarse ``grid``, the value that is no effect at
    all (``neutral``, None if none), search coordinate ``log`` or linear, a weak Gaussian prior
    (``mean``, ``sd`` in the search coordinate's units), parabolic refinement steps
    ``n_refine``; ``refine=False``: fitted on its grid only, never refined or composed."""

    param: str
    lo: float
    hi: float
    grid: tuple
    neutral: float | None = None
    log: bool = False
    mean: float | None = None
    sd: float | None = None
    n_refine: int = 4
    refine: bool = True


@dataclass
class Knobs:
    """The physical parameters the simulator's backends read, as effects leave them.

    Starts from the run configuration (:meth:`from_config`) or neutral values; each effect's
    :meth:`EffectModel.apply` changes its own. Units: rad/s, s, rad, N, N m."""

    max_speed: float | None = None          # rad/s, servo speed limit (None: servo.max_speed)
    time_constant: float | None = None      # s, servo time constant (None: servo.time_constant)
    delay: float = 0.0                      # s, commands act this late
    backlash: float = 0.0                   # rad, total dead band of every joint
    offsets: dict = field(default_factory=dict)    # joint 1..N -> neutral offset rad
    tether: float = 0.0                     # N, pull on the tail segment towards -x
    friction_scale: float = 1.0             # factor on the medium's C_F
    torque_limit: float = math.inf          # N m, servo stall torque
    # generic correction terms of the diagnosis' discovery (block below)
    gains: dict = field(default_factory=dict)      # joint 1..N -> gain on its commanded angle
    lags: dict = field(default_factory=dict)       # joint 1..N -> s its commands act late
    body_force: tuple = (0.0, 0.0)          # N, container frame, at the tether point
    friction_drift: float = 0.0             # 1/s: C_F x (1 + rate t)
    speed_drift: float = 0.0                # 1/s: speed limit x (1 + rate t)
    #: measurement-stage effects as (model, parameters), applied to the markers in this order
    measurements: list = field(default_factory=list)

    @classmethod
    def from_config(cls, cfg) -> "Knobs":
        return cls(max_speed=float(cfg.servo.max_speed),
                   time_constant=float(cfg.servo.time_constant))

    def measure(self, xy: np.ndarray) -> np.ndarray:
        """Marker positions (T, 2) m as the measurement-stage effects report them."""
        for model, params in self.measurements:
            xy = model.measure(xy, params)
        return xy


class EffectModel:
    """One effect: subclass it, fill in the class attributes, override what it changes, and
    decorate the class with :func:`register`."""

    name: ClassVar[str] = ""
    stage: ClassVar[str] = ""
    params: ClassVar[dict] = {}          # parameter name -> Param
    main: ClassVar[str] = ""             # the parameter NAME=VALUE sets
    doc: ClassVar[str] = ""              # one line for --help
    explanation: ClassVar[str] = ""      # the diagnosis' plain words for "this physics was left out"
    #: applied to a finished run (time shift / marker transform) instead of re-simulating
    shortcut: ClassVar[bool] = False
    #: one instance per joint (parameter ``joint``) instead of one per run
    joint_specific: ClassVar[bool] = False

    def apply(self, knobs: Knobs, params: Mapping[str, float]) -> None:
        """Change the simulator's physics knobs (command, servo and medium stages)."""

    def measure(self, xy: np.ndarray, params: Mapping[str, float]) -> np.ndarray:
        """The measured markers (T, 2) m from the simulated ones (measurement stage)."""
        return xy

    def time_shift(self, params: Mapping[str, float]) -> float:
        """Shortcut: the run under this effect is the nominal run this many s later."""
        return 0.0

    def prior(self, cfg) -> Prior | None:
        """The diagnosis' fitting prior for the robot of ``cfg`` (None: not a candidate)."""
        return None

    def instance(self, params: Mapping[str, float]) -> str:
        """What may occur only once in a list of effects (for the error message)."""
        return self.name

    def check(self, params: Mapping[str, float], n_joints: int) -> None:
        """Refuse parameters that do not fit the robot (EffectError)."""


#: name -> registered effect model, in registration order (the order of help texts, of the
#: diagnosis library and of its explanations).
REGISTRY: dict[str, EffectModel] = {}


def register(cls: type[EffectModel]) -> type[EffectModel]:
    """Class decorator: add an effect to :data:`REGISTRY` (its name must be new)."""
    model = cls()
    if not model.name or model.stage not in STAGES:
        raise ValueError(f"effect {cls.__name__}: needs a name and a stage in {STAGES}")
    if model.main not in model.params:
        raise ValueError(f"effect {model.name}: main parameter {model.main!r} not in params")
    if model.name in REGISTRY:
        raise ValueError(f"effect {model.name!r} is already registered")
    REGISTRY[model.name] = model
    return cls


def unregister(name: str) -> None:
    """Remove an effect from the registry (tests that register their own)."""
    REGISTRY.pop(name, None)


def model_of(name: str) -> EffectModel:
    """The registered model of effect ``name`` (EffectError if unknown)."""
    m = REGISTRY.get(name)
    if m is None:
        raise _unknown_effect(name)
    return m


# --------------------------------------------------------------------------------------------
# The effects
# --------------------------------------------------------------------------------------------
@register
class ServoSpeedLimit(EffectModel):
    name = "servo_speed_limit"
    stage = "servo"
    params = {"max_speed": Param("rad/s", 0.05, 50.0)}
    main = "max_speed"
    doc = "servo speed limit max_speed (rad/s) replaces servo.max_speed"
    explanation = ("the servos cannot reach the datasheet speed under load (speed saturation: "
                   "the wave flattens and loses amplitude, more at high frequency)")

    def apply(self, knobs, params):
        knobs.max_speed = params["max_speed"]

    def prior(self, cfg):
        v_max = float(cfg.servo.max_speed)
        return Prior("max_speed", 0.5, v_max, (1.2, 2.2, 3.6, 5.2, 6.5), neutral=v_max,
                     log=True, mean=v_max, sd=3.0)


@register
class CommandLatency(EffectModel):
    name = "command_latency"
    stage = "command"
    params = {"delay": Param("s", 0.0, 1.0)}
    main = "delay"
    doc = "every command takes effect delay (s) after it was sent"
    explanation = ("the commands act late (transport and servo processing delay: a phase lag "
                   "proportional to frequency, equal on every joint)")
    # the robot starts at rest in the pose the first command holds, so a delayed run is the
    # nominal run ``delay`` s later
    shortcut = True

    def apply(self, knobs, params):
        knobs.delay = params["delay"]

    def time_shift(self, params):
        return float(params["delay"])

    def prior(self, cfg):
        return Prior("delay", 0.0, 0.4, tuple(np.round(np.arange(0.01, 0.41, 0.01), 3)),
                     neutral=0.0, mean=0.0, sd=1.0, n_refine=8)


@register
class Backlash(EffectModel):
    name = "backlash"
    stage = "servo"
    params = {"width": Param("rad", 0.0, 0.5)}
    main = "width"
    doc = "total dead band width (rad) between each servo and its joint"
    explanation = ("the gear trains have backlash (a dead band at every reversal: smaller, "
                   "flat-topped joint swings)")

    def apply(self, knobs, params):
        knobs.backlash = params["width"]

    def prior(self, cfg):
        return Prior("width", 0.0, 0.5, (0.02, 0.05, 0.13, 0.27, 0.45), neutral=0.0,
                     mean=0.0, sd=2.0)


@register
class JointOffset(EffectModel):
    name = "joint_offset"
    stage = "command"
    params = {"joint": Param("", 1, 199, None, integer=True, doc="joint number 1..N, head to tail"),
              "offset": Param("rad", -0.5, 0.5)}
    main = "offset"
    doc = "servo `joint` (1..N) holds its neutral offset (rad) off"
    explanation = "one servo's neutral is off (a constant bend: the robot turns)"
    joint_specific = True

    def apply(self, knobs, params):
        knobs.offsets[int(params["joint"])] = float(params["offset"])

    def instance(self, params):
        return f"{self.name} for joint {int(params['joint'])}"

    def check(self, params, n_joints):
        j = int(params["joint"])
        if j > n_joints:
            raise EffectError(f"effect joint_offset: joint = {j} but the robot has "
                              f"{n_joints} joints (1..{n_joints})")

    def prior(self, cfg):
        # the joint is searched over 1..N by the diagnosis; this is the offset's prior
        return Prior("offset", -0.5, 0.5, (-0.12, 0.12), neutral=0.0, mean=0.0, sd=2.0)


@register
class TetherDrag(EffectModel):
    name = "tether_drag"
    stage = "medium"
    params = {"force": Param("N", 0.0, 5.0)}
    main = "force"
    doc = "constant pull force (N) on the tail segment towards -x"
    explanation = "a constant pull on the tail towards -x (the wire bundle drags)"

    def apply(self, knobs, params):
        knobs.tether = params["force"]

    def prior(self, cfg):
        return Prior("force", 0.0, 10.0, (0.4, 1.2, 2.6, 5.0), neutral=0.0, mean=0.0, sd=20.0)


@register
class FrictionScale(EffectModel):
    name = "friction_scale"
    stage = "medium"
    params = {"scale": Param("", 0.0, 10.0)}
    main = "scale"
    doc = "body-particle friction coefficient C_F multiplied by scale"
    explanation = ("the body-particle friction differs from the preset's C_F (changes the slip "
                   "and so the wave efficiency)")

    def apply(self, knobs, params):
        knobs.friction_scale = params["scale"]

    def prior(self, cfg):
        return Prior("scale", 0.25, 4.0, (0.4, 0.7, 1.4, 2.5), neutral=1.0, log=True,
                     mean=1.0, sd=2.0)


#: Camera ground point used by ``camera_scale`` when none is given: above the container centre
#: (CONTRACT §2).
CAMERA_GROUND_POINT = (0.5 * CONTAINER_LENGTH_M, 0.5 * CONTAINER_WIDTH_M)


@register
class CameraScale(EffectModel):
    name = "camera_scale"
    stage = "measurement"
    params = {"scale": Param("", 0.5, 2.0),
              "center_x": Param("m", -10.0, 10.0, CAMERA_GROUND_POINT[0]),
              "center_y": Param("m", -10.0, 10.0, CAMERA_GROUND_POINT[1])}
    main = "scale"
    doc = "tracked marker positions scaled by scale about (center_x, center_y) m"
    explanation = ("the camera calibration is off by a scale factor (every tracked distance and "
                   "speed scaled: a measurement error, not physics)")
    shortcut = True

    def apply(self, knobs, params):
        knobs.measurements.append((self, params))

    def measure(self, xy, params):
        scale = float(params["scale"])
        if scale == 1.0:
            return xy
        c = np.array([params.get("center_x", CAMERA_GROUND_POINT[0]),
                      params.get("center_y", CAMERA_GROUND_POINT[1])])
        return c + scale * (xy - c)

    def prior(self, cfg):
        return Prior("scale", 0.8, 1.25, tuple(np.round(np.linspace(0.8, 1.25, 46), 4)),
                     neutral=1.0, mean=1.0, sd=1.0, n_refine=8)


@register
class TorqueLimit(EffectModel):
    name = "torque_limit"
    stage = "servo"
    params = {"max_torque": Param("N m", 0.001, 100.0)}
    main = "max_torque"
    doc = "servo torque limit (N m): a joint yields where the medium needs more"
    explanation = ("the servos stall where the medium needs more torque than they give (bites at "
                   "the mid-body joints where the load is largest)")

    def apply(self, knobs, params):
        knobs.torque_limit = params["max_torque"]

    def prior(self, cfg):
        # Screening grid only, not refined and not composed (docs/diagnosis.md, Limits): limits
        # well below the robot's torque demand (about 0.6 N m peak for the default robot) stall
        # the body at many times the cost of a nominal replay, and refining walked down to
        # 0.12-0.15 N m, two thirds of a diagnosis' simulation time.
        return Prior("max_torque", 0.05, 3.0, (0.25, 0.4, 0.6), neutral=None, log=True,
                     mean=3.0, sd=3.0, refine=False)


# --------------------------------------------------------------------------------------------
# Generic correction terms for the diagnosis' discovery (sim2real.discovery; issue 15). Not
# CONTRACT §8 effects and not library candidates (no prior): general one-joint, time-varying
# and external-load terms the diagnosis fits when no library effect explains a mismatch.
# --------------------------------------------------------------------------------------------
#: Simulator time (s) between updates of a drifting parameter (piecewise constant).
DRIFT_CHUNK_S = 0.05


class _OneJoint(EffectModel):
    """A term of one servo (parameter ``joint`` 1..N)."""

    joint_specific = True

    def instance(self, params):
        return f"{self.name} for joint {int(params['joint'])}"

    def check(self, params, n_joints):
        j = int(params["joint"])
        if j > n_joints:
            raise EffectError(f"effect {self.name}: joint = {j} but the robot has "
                              f"{n_joints} joints (1..{n_joints})")


@register
class JointGain(_OneJoint):
    name = "joint_gain"
    stage = "command"
    params = {"joint": Param("", 1, 199, None, integer=True, doc="joint number 1..N, head to tail"),
              "gain": Param("", 0.0, 3.0)}
    main = "gain"
    doc = "servo `joint` (1..N) turns gain times its commanded angle (about its neutral)"
    explanation = "one servo does not reach (or overshoots) its commanded amplitude"

    def apply(self, knobs, params):
        knobs.gains[int(params["joint"])] = float(params["gain"])


@register
class JointLag(_OneJoint):
    name = "joint_lag"
    stage = "command"
    params = {"joint": Param("", 1, 199, None, integer=True, doc="joint number 1..N, head to tail"),
              "delay": Param("s", 0.0, 0.5)}
    main = "delay"
    doc = "servo `joint` (1..N) acts on its commands delay (s) late"
    explanation = "one servo acts late while the others are on time"

    def apply(self, knobs, params):
        knobs.lags[int(params["joint"])] = float(params["delay"])


@register
class BodyForce(EffectModel):
    name = "body_force"
    stage = "medium"
    params = {"fx": Param("N", -5.0, 5.0, 0.0), "fy": Param("N", -5.0, 5.0, 0.0)}
    main = "fy"
    doc = ("constant external force (fx, fy) N in the container frame on the tail segment "
           "(where the tether acts)")
    explanation = "a constant external force pushes the body"

    def apply(self, knobs, params):
        knobs.body_force = (float(params["fx"]), float(params["fy"]))


@register
class FrictionDrift(EffectModel):
    name = "friction_drift"
    stage = "medium"
    params = {"rate": Param("1/s", -0.5, 2.0)}
    main = "rate"
    doc = "body-particle friction C_F times (1 + rate t): the medium changes during a run"
    explanation = "the medium's friction drifts during a run"

    def apply(self, knobs, params):
        knobs.friction_drift = float(params["rate"])


@register
class SpeedDrift(EffectModel):
    name = "speed_drift"
    stage = "servo"
    params = {"rate": Param("1/s", -0.25, 1.0)}
    main = "rate"
    doc = "servo speed limit times (1 + rate t): the servos slow (or recover) during a run"
    explanation = "the servos' speed limit drifts during a run"

    def apply(self, knobs, params):
        knobs.speed_drift = float(params["rate"])


#: The discovery terms' effect names (sim2real.discovery builds its term library from them).
DISCOVERY_EFFECTS = ("joint_gain", "joint_lag", "body_force", "friction_drift", "speed_drift")


# --------------------------------------------------------------------------------------------
# Effect values: build, parse, combine
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Effect:
    """One effect with all its parameters filled in (validated by :func:`effect`)."""

    name: str
    params: Mapping[str, float] = field(default_factory=dict)

    @property
    def model(self) -> EffectModel:
        return model_of(self.name)

    def __str__(self) -> str:
        return self.name + "(" + ", ".join(f"{k}={v:g}" for k, v in self.params.items()) + ")"

    def to_dict(self) -> dict:
        return {"effect": self.name, "parameters": dict(self.params)}


def describe_effects() -> str:
    """A help text listing every effect with its parameters, units and ranges."""
    lines = []
    for s in REGISTRY.values():
        ps = ", ".join(f"{k} [{p.lo:g}, {p.hi:g}]{' ' + p.unit if p.unit else ''}"
                       + ("" if p.default is None else f" (default {p.default:g})")
                       for k, p in s.params.items())
        lines.append(f"  {s.name}: {ps} -- {s.doc}")
    return "\n".join(lines)


def _unknown_effect(name: str) -> EffectError:
    return EffectError(f"unknown effect {name!r}; known effects: {', '.join(REGISTRY)}")


def effect(name: str, **params: float) -> Effect:
    """A validated effect, e.g. ``effect("joint_offset", joint=3, offset=0.1)``."""
    spec = model_of(name)
    out: dict[str, float] = {}
    for key in params:
        if key not in spec.params:
            raise EffectError(f"effect {name}: unknown parameter {key!r}; "
                              f"parameters: {', '.join(spec.params)}")
    for key, p in spec.params.items():
        if key not in params:
            if p.default is None:
                raise EffectError(f"effect {name}: parameter {key} is required "
                                  f"({p.unit or 'number'} in [{p.lo:g}, {p.hi:g}])")
            out[key] = float(p.default)
            continue
        v = params[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise EffectError(f"effect {name}: {key} = {v!r} must be a finite number")
        if p.integer and float(v) != int(v):
            raise EffectError(f"effect {name}: {key} = {v!r} must be an integer")
        if not p.lo <= v <= p.hi:
            raise EffectError(f"effect {name}: {key} = {v:g} must be in [{p.lo:g}, {p.hi:g}]"
                              f"{' ' + p.unit if p.unit else ''}")
        out[key] = int(v) if p.integer else float(v)
    return Effect(name, out)


def parse_effects(texts: str | Sequence[str] | None) -> list[Effect]:
    """Parse ``NAME=VALUE`` / ``NAME.PARAM=VALUE`` items (comma-separated; a list of such strings
    is joined) into validated effects, in first-mention order."""
    if texts is None:
        return []
    if isinstance(texts, str):
        texts = [texts]
    raw: dict[str, dict[str, float]] = {}
    for text in texts:
        for item in (t.strip() for t in text.split(",")):
            if not item:
                continue
            if "=" not in item:
                raise EffectError(f"effect {item!r}: expected NAME=VALUE or NAME.PARAM=VALUE "
                                  f"(e.g. servo_speed_limit=4.6)")
            key, _, val = item.partition("=")
            name, _, pname = key.strip().partition(".")
            spec = model_of(name)
            pname = pname or spec.main
            if pname not in spec.params:
                raise EffectError(f"effect {name}: unknown parameter {pname!r}; "
                                  f"parameters: {', '.join(spec.params)}")
            try:
                value = float(val)
            except ValueError:
                raise EffectError(f"effect {name}: {pname} = {val.strip()!r} is not a number") from None
            params = raw.setdefault(name, {})
            if pname in params:
                raise EffectError(f"effect {name}: parameter {pname} given twice")
            params[pname] = value
    return [effect(name, **params) for name, params in raw.items()]


def apply_effects(effects: Iterable[Effect] | None, n_joints: int,
                  knobs: Knobs | None = None) -> Knobs:
    """The :class:`Knobs` under ``effects`` (starting from ``knobs``, default neutral); each
    effect at most once (a joint-specific one once per joint); a joint number beyond
    ``n_joints`` is refused."""
    knobs = knobs if knobs is not None else Knobs()
    seen: set[str] = set()
    for e in effects or ():
        if not isinstance(e, Effect):
            raise EffectError(f"{e!r} is not an Effect (build one with sim_node.effects.effect)")
        model = model_of(e.name)
        model.check(e.params, n_joints)
        what = model.instance(e.params)
        if what in seen:
            raise EffectError(f"effect {what} given twice")
        seen.add(what)
        model.apply(knobs, e.params)
    return knobs


def split_shortcuts(effects: Iterable[Effect]) -> tuple[list[Effect], list[Effect]]:
    """(effects that must be simulated, effects applied to a finished run instead)."""
    sim, post = [], []
    for e in effects:
        (post if model_of(e.name).shortcut else sim).append(e)
    return sim, post


def after_simulation(shortcuts: Sequence[Effect], sample, t_head: np.ndarray,
                     t_tail: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Markers at ``t_head``/``t_tail`` (s) of a run simulated without the ``shortcuts``:
    ``sample(t, which)`` interpolates that run's ``"head"`` or ``"tail"`` markers (T, 2) m at
    times ``t``; the shortcut effects' time shifts and marker transforms are applied."""
    delay = sum(model_of(e.name).time_shift(e.params) for e in shortcuts)
    head = sample(t_head - delay, "head")
    tail = sample(t_tail - delay, "tail")
    for e in shortcuts:
        m = model_of(e.name)
        head, tail = m.measure(head, e.params), m.measure(tail, e.params)
    return head, tail
